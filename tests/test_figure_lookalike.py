"""What the report writes looks like the figures before issue 14 (issue 14, item 3).

Each report figure is rendered twice from the same synthetic series (a few 10⁴ samples per line,
one-sample spikes): as the report drew it before issue 14 (every sample, ``decimate=False``, the
full DejaVu Sans faces, matplotlib's plain ``savefig`` laying the PNG out itself) and as the report
writes it now, through ``save_figure`` (decimated lines, the cut font, one layout for both files,
ticks and text measured once). The PNGs are compared after a 3×3 blur on 8×8-pixel tiles, as in
``tests/test_report_figure_regression.py``: the worst tile's mean grey difference must stay below
0.03 (measured now: 0.003–0.019). Laying the PNG out with the PDF's 72 dpi text metrics (the first
one-layout save) moved axes by a pixel or two and failed this at 0.055–0.134;
``test_the_comparison_sees_a_pdf_metric_layout`` keeps that visible.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest
from figure_styles import full_faces

from fahex_analysis.flightlog import RunId
from fahex_analysis.report import figures as figs

FloatArray = npt.NDArray[np.float64]
Make = Callable[[bool], figs.Figure]
DURATION_S = 25.0  # enough samples that every figure decimates
DPI = 100  # half the report's PNG dpi, to keep the test fast
TILE_PX = 8
TOLERANCE = 0.03  # worst tile's mean grey level difference, grey levels in [0, 1]
SPIKE_T = 19.002


def _series(run: RunId, seed: int) -> figs.RunSeries:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION_S, 1.0 / 250.0)
    ref = np.zeros((t.size, 3))
    ref[(t >= 4) & (t < 7), 0] = 8.0
    ref[(t >= 9) & (t < 12), 1] = -8.0
    ref[(t >= 14) & (t < 17), 2] = 20.0
    att = ref + rng.normal(0.0, 0.1, ref.shape) + 0.5 * np.sin(t / 2.0)[:, None]
    spike = np.argmin(np.abs(t - SPIKE_T))
    att[spike] += (6.0, -6.0, 9.0)
    pos = rng.normal(0.0, 0.001, (t.size, 3)) + 0.02 * np.sin(t / 3.0)[:, None]
    pos[spike] += (0.05, -0.05, 0.05)
    speed = 600.0 + 4.0 * rng.normal(size=(t.size, 6)) + 20 * np.arange(6)
    speed[spike] += 120.0
    return figs.RunSeries(run, t, att, ref, ref - att, pos, t.copy(), speed)


def _cases() -> dict[str, Make]:
    series: dict[figs.Case, figs.RunSeries] = {}
    windows: dict[figs.Case, list[figs.Window]] = {}
    seed = 0
    for exp, conds in {
        "exp1": ("nominal", "cf0.5"),
        "exp2": ("nominal",),
        "exp3": ("nominal", "gust"),
        "exp4": ("50hz",),
    }.items():
        for ctrl in ("geo", "indi"):
            for cond in conds:
                seed += 1
                series[(exp, ctrl, cond)] = _series(RunId(exp, ctrl, cond, 1), seed)
                windows[(exp, ctrl, cond)] = [
                    figs.Window("roll", 3.5, 7.5),
                    figs.Window("load", 8.0, 18.0),
                ]
    rng = np.random.default_rng(11)
    t = np.arange(0.0, DURATION_S, 1.0 / 500.0)
    spike = np.argmin(np.abs(t - SPIKE_T))
    w = 650.0 + 10 * np.sin(t)[:, None] + rng.normal(0.0, 1.0, (t.size, 6))
    w[spike] += 80.0
    cols = [f"w_cmd_{i}" for i in range(1, 7)]
    logged = pd.DataFrame(w, columns=cols).assign(t=t)
    recomputed = pd.DataFrame(w + rng.normal(0.0, 1.0, w.shape), columns=cols).assign(t=t)
    wrench = rng.normal(0.0, 0.1, (t.size, 6))
    wrench[(t >= 8) & (t < 18), 2] -= 4.9
    wrench[spike] += 3.0
    dist = pd.DataFrame(wrench, columns=["fx", "fy", "fz", "mx", "my", "mz"]).assign(t=t)
    load = [figs.Window("load", 8.0, 18.0)]
    return {
        "fig1_exp1": lambda d: figs.figure_exp1(series, windows, decimate=d),
        "fig2_exp2": lambda d: figs.figure_exp2(series, windows, decimate=d),
        "fig3_exp3": lambda d: figs.figure_exp3(series, windows, decimate=d),
        "fig4_exp4_50hz": lambda d: figs.figure_exp4(series, decimate=d),
        "replay_residual": lambda d: figs.figure_replay_residual(
            logged, recomputed, title="exp1_geo_nominal_run01", decimate=d
        ),
        "disturbance_exp2": lambda d: figs.figure_disturbance(
            dist, load, title="exp2_indi_nominal_run01", decimate=d
        ),
    }


def _grey_tiles(png: Path) -> FloatArray:
    """Grey levels of ``png`` after a 3×3 box blur, averaged over TILE_PX × TILE_PX blocks."""
    import matplotlib.image

    grey = np.asarray(matplotlib.image.imread(png), dtype=np.float64)[..., :3].mean(axis=2)
    pad = np.pad(grey, 1, mode="edge")
    h, w = grey.shape
    blur = sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0
    h, w = h // TILE_PX * TILE_PX, w // TILE_PX * TILE_PX
    tiles = blur[:h, :w].reshape(h // TILE_PX, TILE_PX, w // TILE_PX, TILE_PX).mean(axis=(1, 3))
    return np.asarray(tiles, dtype=np.float64)


def _worst(a: FloatArray, b: FloatArray) -> float:
    assert a.shape == b.shape, f"image sizes differ: {a.shape} vs {b.shape}"
    return float(np.max(np.abs(a - b)))


def _previous(make: Make, png: Path) -> FloatArray:
    """The rendering before issue 14: every sample, full faces, plain savefig."""
    with full_faces(), figs._style():
        make(False).savefig(png, format="png", dpi=DPI)
    return _grey_tiles(png)


def _written(make: Make, folder: Path, stem: str) -> Path:
    """The PNG the report writes now (``save_figure``)."""
    return figs.save_figure(make(True), folder, stem, dpi=DPI)[1]


@pytest.fixture(scope="module")
def cases() -> dict[str, Make]:
    return _cases()


@pytest.fixture(scope="module")
def previous(cases: dict[str, Make], tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("previous")
    out = {}
    for stem, make in cases.items():
        _previous(make, folder / f"{stem}.png")
        out[stem] = folder / f"{stem}.png"
    return out


@pytest.mark.parametrize("stem", list(_cases()))
def test_written_figure_looks_like_the_previous_rendering(
    cases: dict[str, Make], previous: dict[str, Path], stem: str, tmp_path: Path
) -> None:
    now = _grey_tiles(_written(cases[stem], tmp_path, stem))
    worst = _worst(_grey_tiles(previous[stem]), now)
    assert worst < TOLERANCE, f"{stem}: worst tile differs by {worst:.3f}"


@pytest.mark.parametrize("stem", ["fig4_exp4_50hz", "disturbance_exp2"])
def test_written_png_is_plain_savefigs_pixel_for_pixel(
    cases: dict[str, Make], stem: str, tmp_path: Path
) -> None:
    # The same decimated figure: save_figure's one layout, fixed ticks and measured-once text
    # give the PNG savefig lays out and draws on its own, to the pixel.
    import matplotlib.image

    with figs._style():
        cases[stem](True).savefig(tmp_path / "plain.png", format="png", dpi=DPI)
    now = _written(cases[stem], tmp_path, "now")
    np.testing.assert_array_equal(
        matplotlib.image.imread(tmp_path / "plain.png"), matplotlib.image.imread(now)
    )


def test_the_comparison_sees_a_pdf_metric_layout(
    cases: dict[str, Make],
    previous: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The first one-layout save measured the PNG's text as the PDF does (72 dpi): its axes sat a
    # pixel or two off and the worst tile differed by 0.05. The comparison must see that.
    from matplotlib.backends.backend_pdf import FigureCanvasPdf

    def pdf_metrics(fig: figs.Figure, dpi: float) -> None:
        engine, canvas, old_dpi = fig.get_layout_engine(), fig.canvas, fig.dpi
        assert engine is not None
        FigureCanvasPdf(fig)
        try:
            engine.execute(fig)
        finally:
            fig.set_canvas(canvas)
            fig.dpi = old_dpi

    monkeypatch.setattr(figs, "_lay_out", pdf_metrics)
    stem = "disturbance_exp2"  # 0.061 (fig1 0.055, fig2 0.057, fig4 0.13, replay 0.12)
    worst = _worst(_grey_tiles(previous[stem]), _grey_tiles(_written(cases[stem], tmp_path, stem)))
    assert worst >= TOLERANCE, f"a PDF-metric layout should show, but differs by {worst:.3f}"
