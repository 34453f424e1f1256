"""The report's fast figures look like the ones before: min/max per column keeps every peak.

Each report figure is drawn twice from the same synthetic series (a few 10⁴ samples per line,
with one-sample spikes): as before issue 14 (every sample, ``decimate=False``, the full DejaVu
Sans faces) and as the report draws it now (decimated, the cut font), both through matplotlib's
plain ``savefig`` (``tests/test_report_figure_fonts.py`` checks that ``save_figure``'s fixed
ticks and cut font change no pixel of the previous save path). The PNGs are compared after a small
blur, block-averaged to coarse tiles: the worst tile must stay within a coarse tolerance. A
decimator that drops a spike (plain striding) makes the same comparison fail, so the test can see
a lost peak.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
import pytest

from fahex_analysis.flightlog import RunId
from fahex_analysis.report import figures as figs
from fahex_analysis.report.decimate import minmax_decimate

FloatArray = npt.NDArray[np.float64]
DURATION_S = 25.0  # enough samples that every figure decimates
DPI = 100  # half the report's PNG dpi, to keep the test fast; decimation is 4× finer still
TILE_PX = 8  # the tiles compared: 8×8 pixels (2 mm at 100 dpi)
TOLERANCE = 0.03  # worst tile's mean grey level difference, grey levels in [0, 1]
SPIKE_T = 19.002  # a one-sample excursion every panel must still show


# --- the decimator on its own ------------------------------------------------------------------


def test_minmax_decimate_keeps_every_columns_extremes_and_ends() -> None:
    rng = np.random.default_rng(3)
    x = np.sort(rng.uniform(0.0, 10.0, 50_000))
    y = rng.normal(0.0, 1.0, x.size)
    y[[17, 20_000, 49_990]] = [40.0, -55.0, 33.0]  # single-sample spikes
    n_bins = 300
    xd, yd = minmax_decimate(x, y, n_bins)
    assert xd.size <= 4 * n_bins
    assert xd[0] == x[0] and xd[-1] == x[-1] and np.all(np.diff(xd) >= 0)
    assert {40.0, -55.0, 33.0} <= set(yd.tolist())
    col = np.minimum(((x - x[0]) * (n_bins / (x[-1] - x[0]))).astype(int), n_bins - 1)
    col_d = np.minimum(((xd - x[0]) * (n_bins / (x[-1] - x[0]))).astype(int), n_bins - 1)
    for k in range(n_bins):  # per column: the same min and max as the full line
        assert yd[col_d == k].max() == y[col == k].max()
        assert yd[col_d == k].min() == y[col == k].min()
    kept = np.searchsorted(x, xd)
    np.testing.assert_array_equal(y[kept], yd)  # samples are kept, not invented


def test_minmax_decimate_keeps_gaps_and_leaves_short_lines_alone() -> None:
    x = np.linspace(0.0, 1.0, 10_000)
    y = np.sin(40 * x)
    y[4_000:4_500] = np.nan
    xd, yd = minmax_decimate(x, y, 100)
    assert np.isnan(yd).any() and xd.size <= 500
    gap = xd[np.isnan(yd)]
    assert gap.min() >= x[4_000] and gap.max() <= x[4_499]
    short_x, _ = minmax_decimate(x[:300], y[:300], 100)
    np.testing.assert_array_equal(short_x, x[:300])
    with pytest.raises(ValueError, match="1-D of one length"):
        minmax_decimate(x, y[:-1], 100)


# --- the figures ---------------------------------------------------------------------------------


def _series(run: RunId, seed: int) -> figs.RunSeries:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION_S, 1.0 / 250.0)  # the Vicon rate
    ref = np.zeros((t.size, 3))
    ref[(t >= 4) & (t < 7), 0] = 8.0
    ref[(t >= 9) & (t < 12), 1] = -8.0
    ref[(t >= 14) & (t < 17), 2] = 20.0
    att = ref + rng.normal(0.0, 0.1, ref.shape) + 0.5 * np.sin(t / 2.0)[:, None]
    att[np.argmin(np.abs(t - SPIKE_T))] += (6.0, -6.0, 9.0)
    err = ref - att
    pos = rng.normal(0.0, 0.001, (t.size, 3)) + 0.02 * np.sin(t / 3.0)[:, None]
    pos[np.argmin(np.abs(t - SPIKE_T))] += (0.05, -0.05, 0.05)
    t_rotor = np.arange(0.0, DURATION_S, 1.0 / 250.0)
    speed = 600.0 + 4.0 * rng.normal(size=(t_rotor.size, 6)) + 20 * np.arange(6)
    speed[np.argmin(np.abs(t_rotor - SPIKE_T))] += 120.0
    return figs.RunSeries(run, t, att, ref, err, pos, t_rotor, speed)


def _frames() -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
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
    return logged, recomputed, dist


def _cases() -> dict[str, Callable[[bool], figs.Figure]]:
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
                windows[(exp, ctrl, cond)] = [("roll", 3.5, 7.5), ("load", 8.0, 18.0)]
    logged, recomputed, dist = _frames()
    return {
        "fig1_exp1": lambda d: figs.figure_exp1(series, windows, decimate=d),
        "fig2_exp2": lambda d: figs.figure_exp2(series, windows, decimate=d),
        "fig3_exp3": lambda d: figs.figure_exp3(series, windows, decimate=d),
        "fig4_exp4_50hz": lambda d: figs.figure_exp4(series, decimate=d),
        "replay_residual": lambda d: figs.figure_replay_residual(logged, recomputed, decimate=d),
        "disturbance_exp2": lambda d: figs.figure_disturbance(
            dist, [("load", 8.0, 18.0)], decimate=d
        ),
    }


def _grey_tiles(png: Path, tile: int = TILE_PX) -> FloatArray:
    """Grey levels of ``png`` after a 3×3 box blur, averaged over ``tile``×``tile`` blocks."""
    import matplotlib.image

    rgb = np.asarray(matplotlib.image.imread(png), dtype=np.float64)[..., :3]
    grey = rgb.mean(axis=2)
    pad = np.pad(grey, 1, mode="edge")
    h, w = grey.shape
    blur = sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0
    h, w = h // tile * tile, w // tile * tile
    tiles = blur[:h, :w].reshape(h // tile, tile, w // tile, tile).mean(axis=(1, 3))
    return np.asarray(tiles, dtype=np.float64)


@contextlib.contextmanager
def _before() -> Iterator[None]:
    """Figures made and saved as before issue 14: the style without the cut font."""
    import matplotlib

    @contextlib.contextmanager
    def plain() -> Iterator[None]:
        with matplotlib.rc_context(dict(figs._STYLE)):
            yield

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(figs, "_style", plain)
        yield


def _render(make: Callable[[bool], figs.Figure], decimate: bool, png: Path) -> FloatArray:
    # The PNG as savefig writes it in the report's style (no path simplification); the full
    # rendering also in the full DejaVu Sans faces, as before the cut font.
    with contextlib.nullcontext() if decimate else _before(), figs._style():
        make(decimate).savefig(png, format="png", dpi=DPI)
    return _grey_tiles(png)


def _worst(a: FloatArray, b: FloatArray) -> float:
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b)))


@pytest.fixture(scope="module")
def cases() -> dict[str, Callable[[bool], figs.Figure]]:
    return _cases()


@pytest.fixture(scope="module")
def full_renderings(
    cases: dict[str, Callable[[bool], figs.Figure]], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, FloatArray]:
    """Each figure drawn with every sample: the rendering before decimation."""
    folder = tmp_path_factory.mktemp("full")
    return {stem: _render(make, False, folder / f"{stem}.png") for stem, make in cases.items()}


@pytest.mark.parametrize("stem", list(_cases()))
def test_decimated_figure_matches_the_full_rendering(
    cases: dict[str, Callable[[bool], figs.Figure]],
    full_renderings: dict[str, FloatArray],
    stem: str,
    tmp_path: Path,
) -> None:
    worst = _worst(full_renderings[stem], _render(cases[stem], True, tmp_path / "thin.png"))
    assert worst < TOLERANCE, f"{stem}: worst tile differs by {worst:.3f}"


def test_the_comparison_sees_a_lost_peak(
    cases: dict[str, Callable[[bool], figs.Figure]],
    full_renderings: dict[str, FloatArray],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def striding(x: npt.ArrayLike, y: npt.ArrayLike, n_bins: int) -> tuple[FloatArray, FloatArray]:
        xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        step = max(1, xa.size // (2 * n_bins))
        return xa[::step], ya[::step]  # keeps 2 samples per column and drops the spikes

    monkeypatch.setattr(figs, "minmax_decimate", striding)
    stem = "fig4_exp4_50hz"
    worst = _worst(full_renderings[stem], _render(cases[stem], True, tmp_path / "strided.png"))
    assert worst >= TOLERANCE, f"striding lost the spikes but the tiles differ by {worst:.3f}"
