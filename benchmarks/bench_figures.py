"""Benchmark the report's six figures: draw and save (PDF + PNG) time, before and after issue 14.

    python benchmarks/bench_figures.py                      # 40 s runs (exp1's full length)
    python benchmarks/bench_figures.py --duration-s 120 --repeat 3
    python benchmarks/bench_figures.py --profile fig1_exp1  # cProfile of one figure's save
    python benchmarks/bench_figures.py --no-full --baseline /tmp/figures_before.py

Builds the six figures in-process from synthetic series shaped like a campaign's representative
runs (Vicon 250 Hz, ESC and rotor commands 500 Hz, steps, noise and one-sample spikes). Up to four
ways of making each figure, in one run so the columns compare:

- "full", the report before issue 14: every sample (``decimate=False``), the full DejaVu Sans
  faces, matplotlib's plain ``savefig`` of the PDF and the PNG (each laying the figure out again);
- "prev", ``save_figure`` before item 3's last pass: decimated lines, the cut font, one layout
  measured with the PDF's metrics (the PNG's axes a pixel or two off), ticks held fixed, a second
  font subset for the characters past U+00FF;
- "base" (with ``--baseline PATH``): another version's ``report/figures.py`` loaded from PATH,
  its figure functions and ``save_figure``, for a before/after in one process, e.g.
  ``git show HEAD:report/figures.py > /tmp/figures_before.py``;
- "thin", the report now: ``save_figure`` laying out once with the PNG's own metrics, each text
  laid out and each axis ticked once per state, Ticks made for the values in view only
  (``figure_memo``), the PDF drawn from the PNG's draw (``figure_replay``), the collector
  paused, one font subset per face, PNG zlib level 3.

Per figure it prints the draw time (building the Figure) and the save time (PDF + PNG), wall /
CPU, best of ``--repeat`` (the ways taken in turn, so a change in the machine's load reaches
each), and the ratio of the first column's total CPU to thin's. One process, one core: what one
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
from typing import Any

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


def figure_makers(duration_s: float, module: Any = figs) -> dict[str, Make]:
    """The six report figures by stem, each a function of ``decimate``, drawn by ``module``
    (``report/figures.py``, or another version of it)."""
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
    m = module
    return {
        "fig1_exp1": lambda d: m.figure_exp1(series, windows, decimate=d),
        "fig2_exp2": lambda d: m.figure_exp2(series, windows, decimate=d),
        "fig3_exp3": lambda d: m.figure_exp3(series, windows, decimate=d),
        "fig4_exp4_50hz": lambda d: m.figure_exp4(series, decimate=d),
        "replay_residual": lambda d: m.figure_replay_residual(
            logged, recomputed, title="exp1_geo_nominal_01", decimate=d
        ),
        "disturbance_exp2": lambda d: m.figure_disturbance(
            dist, [("load", 8.0, 18.0)], title="exp2_indi_nominal_01", decimate=d
        ),
    }


def load_baseline(path: Path) -> Any:
    """Another version's ``report/figures.py``, imported from ``path`` as its own module."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_figures_baseline", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--baseline {path}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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


Save = Callable[[figs.Figure, Path, str], object]


def _one_best(make: Make, decimate: bool, save: Save, folder: Path) -> tuple[float, ...]:
    """(draw wall, draw CPU, save wall, save CPU) [s] of one figure, made and saved once."""
    fig, dw, dc = _timed(lambda: make(decimate))
    assert isinstance(fig, figs.Figure)
    _, sw, sc = _timed(functools.partial(save, fig, folder, "fig"))
    return dw, dc, sw, sc


def measure(
    ways: dict[str, tuple[Make, Save]], folder: Path, repeat: int
) -> dict[str, tuple[float, ...]]:
    """Best-of-``repeat`` (draw wall, draw CPU, save wall, save CPU) [s] of one figure per way.

    The ways take turns in each round, so a change in the machine's load reaches each of them.
    "full" (before issue 14) draws every sample in the full faces; the others decimate.
    """
    best = {way: (float("inf"),) * 4 for way in ways}
    for _ in range(repeat):
        for way, (make, save) in ways.items():
            with _full_fonts() if way == "full" else contextlib.nullcontext():
                got = _one_best(make, way != "full", save, folder)
            best[way] = tuple(min(a, b) for a, b in zip(best[way], got, strict=True))
    return best


def _ways(
    stem: str, makers: dict[str, Make], baseline: dict[str, Make] | None, base: Any, full: bool
) -> dict[str, tuple[Make, Save]]:
    ways: dict[str, tuple[Make, Save]] = {}
    if full:
        ways["full"] = (makers[stem], plain_save)
        ways["prev"] = (makers[stem], previous_save)
    if baseline is not None:
        ways["base"] = (baseline[stem], base.save_figure)
    ways["thin"] = (makers[stem], figs.save_figure)
    return ways


def _warm(
    makers: dict[str, Make], baseline: dict[str, Make] | None, base: Any, folder: Path
) -> None:
    """Imports, font set-up and caches, before anything is timed."""
    figs.save_figure(makers["fig4_exp4_50hz"](True), folder, "warm")
    previous_save(makers["fig4_exp4_50hz"](True), folder, "warm")
    with _full_fonts():
        plain_save(makers["fig4_exp4_50hz"](False), folder, "warm")
    if baseline is not None:
        base.save_figure(baseline["fig4_exp4_50hz"](True), folder, "warm")


def _print_table(got: dict[str, dict[str, tuple[float, ...]]]) -> None:
    ways = list(next(iter(got.values())))
    head = "  ".join(f"{part} {way:<5}" for part in ("draw", "save", "total") for way in ways)
    print(f"{'figure':<17} {head}" + (f"  {ways[0]}/thin" if len(ways) > 1 else ""))
    for stem, row in got.items():
        cells = [f"{row[w][0]:5.2f}/{row[w][1]:4.2f}" for w in ways]
        cells += [f"{row[w][2]:5.2f}/{row[w][3]:4.2f}" for w in ways]
        cells += [f"{row[w][0] + row[w][2]:5.2f}/{row[w][1] + row[w][3]:4.2f}" for w in ways]
        tail = ""
        if len(ways) > 1:
            first, thin = row[ways[0]], row["thin"]
            tail = f"  {(first[1] + first[3]) / (thin[1] + thin[3]):6.2f}x"  # CPU
        print(f"{stem:<17} " + "  ".join(cells) + tail)


def main(argv: list[str] | None = None) -> int:
    """Entry point: time (or profile) each figure's draw and save, full vs decimated."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--duration-s", type=float, default=40.0, help="run length [s] (40)")
    p.add_argument("--repeat", type=int, default=2, help="best of this many (2)")
    p.add_argument("--only", default="", help="comma list of figure stems (default all)")
    p.add_argument("--profile", default="", help="a figure stem: cProfile its decimated save")
    p.add_argument("--no-full", action="store_true", help="leave out 'full' and 'prev'")
    p.add_argument("--baseline", type=Path, help="another version's report/figures.py: 'base'")
    args = p.parse_args(argv)
    makers = figure_makers(args.duration_s)
    base = load_baseline(args.baseline) if args.baseline else None
    baseline = figure_makers(args.duration_s, base) if base is not None else None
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
        unknown = sorted(set(stems) - set(makers))
        if unknown:
            raise SystemExit(f"--only: unknown figure(s) {', '.join(unknown)}")
        _warm(makers, baseline, base, folder)
        print(f"{args.duration_s:g} s runs; best of {args.repeat}; seconds, wall / CPU")
        got = {
            stem: measure(
                _ways(stem, makers, baseline, base, not args.no_full), folder, args.repeat
            )
            for stem in stems
        }
        _print_table(got)
    return 0


if __name__ == "__main__":
    sys.exit(main())
