"""Benchmark the report's six figures: draw and save (PDF + PNG) time, before and after issue 14.

    python benchmarks/bench_figures.py                      # 40 s runs (exp1's full length)
    python benchmarks/bench_figures.py --duration-s 120 --repeat 3
    python benchmarks/bench_figures.py --profile fig1_exp1  # cProfile of one figure's save

Builds the six figures in-process from synthetic series shaped like a campaign's representative
runs (Vicon 250 Hz, ESC and rotor commands 500 Hz, steps, noise and one-sample spikes). Three ways
of making each figure, in one run so the columns compare:

- "full", the report before issue 14: every sample (``decimate=False``), the full DejaVu Sans
  faces, matplotlib's plain ``savefig`` of the PDF and the PNG (each laying the figure out again);
- "prev", ``save_figure`` before item 3's last pass: decimated lines, the cut font, one layout
  measured with the PDF's metrics (the PNG's axes a pixel or two off), ticks held fixed, a second
  font subset for the characters past U+00FF;
- "thin", the report now: ``save_figure`` laying out once with the PNG's own metrics, each text
  and each axis's ticks computed once per state (``_measured_once``), one font subset per face,
  PNG zlib level 3.

Per figure it prints the draw time (building the Figure) and the save time (PDF + PNG), wall /
CPU, best of ``--repeat``, and the full / thin ratio of the total. One process, one core: what one
report worker spends per figure. The machine's load moves these numbers by tens of percent;
compare columns of one run. "full" swaps ``figures._style`` for the plain style (the full faces)
while it runs: the figure functions take their fonts from it.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import functools
import pstats
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pandas as pd

from fahex_analysis.flightlog import RunId
from fahex_analysis.report import figures as figs

Make = Callable[[bool], figs.Figure]


def _series(run: RunId, duration_s: float, seed: int) -> figs.RunSeries:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / 250.0)  # Vicon
    ref = np.zeros((t.size, 3))
    ref[(t >= 4) & (t < 7), 0] = 8.0
    ref[(t >= 9) & (t < 12), 1] = -8.0
    ref[(t >= 14) & (t < 17), 2] = 20.0
    att = ref + rng.normal(0.0, 0.1, ref.shape) + 0.5 * np.sin(t / 2.0)[:, None]
    spike = np.argmin(np.abs(t - 0.76 * duration_s))
    att[spike] += (6.0, -6.0, 9.0)
    pos = rng.normal(0.0, 0.001, (t.size, 3)) + 0.02 * np.sin(t / 3.0)[:, None]
    t_rotor = np.arange(0.0, duration_s, 1.0 / 500.0)  # ESC
    speed = 600.0 + 4.0 * rng.normal(size=(t_rotor.size, 6)) + 20 * np.arange(6)
    return figs.RunSeries(run, t, att, ref, ref - att, pos, t_rotor, speed)


def _frames(duration_s: float) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    rng = np.random.default_rng(11)
    t = np.arange(0.0, duration_s, 1.0 / 500.0)
    w = 650.0 + 10 * np.sin(t)[:, None] + rng.normal(0.0, 1.0, (t.size, 6))
    cols = [f"w_cmd_{i}" for i in range(1, 7)]
    logged = pd.DataFrame(w, columns=cols).assign(t=t)
    recomputed = pd.DataFrame(w + rng.normal(0.0, 1.0, w.shape), columns=cols).assign(t=t)
    wrench = rng.normal(0.0, 0.1, (t.size, 6))
    wrench[(t >= 8) & (t < 18), 2] -= 4.9
    dist = pd.DataFrame(wrench, columns=["fx", "fy", "fz", "mx", "my", "mz"]).assign(t=t)
    return logged, recomputed, dist


def figure_makers(duration_s: float) -> dict[str, Make]:
    """The six report figures by stem, each a function of ``decimate``."""
    series: dict[figs.Case, figs.RunSeries] = {}
    windows: dict[figs.Case, list[figs.Window]] = {}
    cases = {
        "exp1": ("nominal", "cf0.5"),
        "exp2": ("nominal",),
        "exp3": ("nominal", "gust"),
        "exp4": ("50hz",),
    }
    seed = 0
    for exp, conds in cases.items():
        for ctrl in ("geo", "indi"):
            for cond in conds:
                seed += 1
                series[(exp, ctrl, cond)] = _series(RunId(exp, ctrl, cond, 1), duration_s, seed)
                windows[(exp, ctrl, cond)] = [("roll", 3.5, 7.5), ("load", 8.0, 18.0)]
    logged, recomputed, dist = _frames(duration_s)
    return {
        "fig1_exp1": lambda d: figs.figure_exp1(series, windows, decimate=d),
        "fig2_exp2": lambda d: figs.figure_exp2(series, windows, decimate=d),
        "fig3_exp3": lambda d: figs.figure_exp3(series, windows, decimate=d),
        "fig4_exp4_50hz": lambda d: figs.figure_exp4(series, decimate=d),
        "replay_residual": lambda d: figs.figure_replay_residual(
            logged, recomputed, title="exp1_geo_nominal_01", decimate=d
        ),
        "disturbance_exp2": lambda d: figs.figure_disturbance(
            dist, [("load", 8.0, 18.0)], title="exp2_indi_nominal_01", decimate=d
        ),
    }


def _timed(fn: Callable[[], object]) -> tuple[object, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - wall, time.process_time() - cpu


@contextlib.contextmanager
def _plain_style() -> Iterator[None]:
    """The style without the cut font: text in the full DejaVu Sans faces, as before."""
    import matplotlib

    with matplotlib.rc_context(dict(figs._STYLE)):
        yield


@contextlib.contextmanager
def _full_fonts() -> Iterator[None]:
    """Make and save figures with the full faces (the figure functions read ``_style``)."""
    style = figs._style
    figs._style = _plain_style  # type: ignore[assignment]
    try:
        yield
    finally:
        figs._style = style  # type: ignore[assignment]


def plain_save(fig: figs.Figure, folder: Path, stem: str) -> None:
    """PDF + PNG the way ``savefig`` does it on its own: each file lays the figure out again."""
    with figs._style():
        fig.savefig(folder / f"{stem}.pdf", metadata={"CreationDate": None, "ModDate": None})
        fig.savefig(folder / f"{stem}.png", dpi=figs.PNG_DPI, metadata={"Software": None})


def lay_out_for_pdf(fig: figs.Figure) -> None:
    """The previous save's layout: the engine once, measuring text as the PDF does (72 dpi)."""
    from matplotlib.backends.backend_pdf import FigureCanvasPdf

    engine = fig.get_layout_engine()
    assert engine is not None
    canvas, dpi = fig.canvas, fig.dpi
    FigureCanvasPdf(fig)
    try:
        engine.execute(fig)
    finally:
        fig.set_canvas(canvas)
        fig.dpi = dpi


def previous_save(fig: figs.Figure, folder: Path, stem: str) -> None:
    """PDF + PNG as ``save_figure`` did before: PDF-metric layout, fixed ticks, cut font."""
    import matplotlib

    with figs._style(), matplotlib.rc_context({"ps.fonttype": 3}):
        engine = fig.get_layout_engine()
        lay_out_for_pdf(fig)
        fig.set_layout_engine(None)
        try:
            with figs._ticks_fixed(fig):
                fig.savefig(
                    folder / f"{stem}.pdf", metadata={"CreationDate": None, "ModDate": None}
                )
                fig.savefig(folder / f"{stem}.png", dpi=figs.PNG_DPI, metadata={"Software": None})
        finally:
            fig.set_layout_engine(engine)


WAYS = ("full", "prev", "thin")


def measure(make: Make, way: str, folder: Path, repeat: int) -> tuple[float, ...]:
    """Best-of-``repeat`` (draw wall, draw CPU, save wall, save CPU) [s] of one figure.

    ``way``: "full" (before issue 14), "prev" (the previous ``save_figure``) or "thin" (now).
    """
    save = {"full": plain_save, "prev": previous_save, "thin": figs.save_figure}[way]
    decimate = way != "full"
    best = [float("inf")] * 4
    for _ in range(repeat):
        with _full_fonts() if way == "full" else contextlib.nullcontext():
            fig, dw, dc = _timed(lambda: make(decimate))
            assert isinstance(fig, figs.Figure)
            _, sw, sc = _timed(functools.partial(save, fig, folder, "fig"))
        best = [min(a, b) for a, b in zip(best, (dw, dc, sw, sc), strict=True)]
    return tuple(best)


def main(argv: list[str] | None = None) -> int:
    """Entry point: time (or profile) each figure's draw and save, full vs decimated."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--duration-s", type=float, default=40.0, help="run length [s] (40)")
    p.add_argument("--repeat", type=int, default=2, help="best of this many (2)")
    p.add_argument("--only", default="", help="comma list of figure stems (default all)")
    p.add_argument("--profile", default="", help="a figure stem: cProfile its decimated save")
    p.add_argument("--no-full", action="store_true", help="time only 'thin' (now)")
    args = p.parse_args(argv)
    makers = figure_makers(args.duration_s)
    with tempfile.TemporaryDirectory(prefix="bench-figures-") as tmp:
        folder = Path(tmp)
        if args.profile:
            fig = makers[args.profile](True)
            figs.save_figure(fig, folder, "warm")
            prof = cProfile.Profile()
            prof.runcall(figs.save_figure, fig, folder, "fig")
            pstats.Stats(prof).sort_stats("cumulative").print_stats(40)
            return 0
        stems = [s for s in args.only.split(",") if s] or list(makers)
        figs.save_figure(makers["fig4_exp4_50hz"](True), folder, "warm")  # fonts, imports
        previous_save(makers["fig4_exp4_50hz"](True), folder, "warm")
        with _full_fonts():
            plain_save(makers["fig4_exp4_50hz"](False), folder, "warm")
        ways = ("thin",) if args.no_full else WAYS
        print(f"{args.duration_s:g} s runs; best of {args.repeat}; seconds, wall / CPU")
        head = "  ".join(f"{part} {way:<5}" for part in ("draw", "save", "total") for way in ways)
        print(f"{'figure':<17} {head}" + ("  full/thin" if len(ways) > 1 else ""))
        for stem in stems:
            got = {way: measure(makers[stem], way, folder, args.repeat) for way in ways}
            cells = [f"{got[w][0]:5.2f}/{got[w][1]:4.2f}" for w in ways]
            cells += [f"{got[w][2]:5.2f}/{got[w][3]:4.2f}" for w in ways]
            cells += [f"{got[w][0] + got[w][2]:5.2f}/{got[w][1] + got[w][3]:4.2f}" for w in ways]
            ratio = (got["full"][0] + got["full"][2]) / (got["thin"][0] + got["thin"][2])
            print(f"{stem:<17} " + "  ".join(cells) + (f"  {ratio:5.1f}x" if len(ways) > 1 else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
