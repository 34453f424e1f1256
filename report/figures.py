"""The report's figures: the paper's four, the replay residual plot and the disturbance wrench.

Every function takes plain data and returns a ``matplotlib.figure.Figure`` drawn on an Agg canvas
inside the function: importing this module selects no backend and touches no global rcParams
(styling goes through ``rc_context``). Sizes follow an IEEE two-column paper (3.5 in column,
7.16 in page width). ``save_figure`` writes PDF + PNG deterministically (no creation date, fixed
dpi, fixed hash salt), so two runs give byte-identical files.

Lines are thinned to what the figure can show before they are drawn (``decimate.minmax_decimate``,
min/max per column at twice the PNG resolution, so peaks survive): a run's 10⁴–10⁵ samples per
line become a few thousand vertices. ``decimate=False`` draws every sample (the reference the
regression test compares against). Once thinned, a save's cost is matplotlib's per-axes work
(ticks, text, layout) and the PDF's font subsets, not the lines. What ``save_figure`` does about
it (``benchmarks/bench_figures.py`` times each figure, before and after):

- Text is set in a private copy of DejaVu Sans cut, once per process and cached on disk, to the
  glyphs figures use (``_register_report_fonts``). The PDF embeds fonts as Type 42 (TrueType;
  IEEE PDF eXpress rejects Type 3) and subsets each with fontTools, which on the full 750 kB
  face took 0.3–0.5 s per font and file; on the cut face it takes milliseconds. The glyphs,
  metrics and kerning are DejaVu Sans's: the PNGs are pixel-identical. mathtext keeps the full
  faces (its only other font set moves sub- and superscripts), so the two figures with
  ``$…$`` axis labels still pay for one or two full-face subsets.
- The layout engine runs once, measuring text as the PNG is drawn (Agg at the PNG's dpi, what
  savefig's own layout pass does), and both files are drawn with no engine, so each file is
  drawn once (savefig alone draws twice per file). The PNG is plain savefig's to the pixel; the
  PDF takes the same layout (figure fractions). Measuring with the PDF's 72 dpi metrics instead
  moved the PNG's axes by a pixel or two (``tests/test_figure_lookalike.py``).
- After the layout the ticks are held fixed for the two draws (``_ticks_fixed``): the same
  values and labels, without asking the locators and formatters again on every pass.
- While saving, each text is laid out and each axis ticked and its tick labels boxed once per
  state (``figure_memo.measured_once``): the layout engine and the draws ask for them many
  times over (four spines, label alignment, tight boxes), and matplotlib recomputes them on
  every call. Ticks are made for the values in view only (matplotlib makes one for every
  locator value, two beyond the view on each side, and draws those in view): the ticks drawn
  and their labels are the same, with 30 % fewer Tick artists made.
- The PDF is drawn from the PNG's draw (``figure_replay``): the renderer calls of the PNG's
  walk over the artists are made again on the PDF renderer in points, so the figure is walked
  once per save. The PDF's operators, paths, colours and fonts are those of its own walk; a
  text sits where the PNG measured it, as in the PNG (within a point of the PDF's own
  measure, 2.2 pt for the last entry of a four-column legend). Its page is written to its
  zlib stream in one call rather than one per operator.
- No cyclic garbage collection while a figure is drawn or saved (``_gc_paused``).
- Each font face is embedded as one subset (``ps.fonttype`` 42, which matplotlib 3.11's PDF
  backend reads to size its subsets), and the PNG is compressed at zlib level 3.

Dense lines stay vector in the PDF: decimated, they are no longer where a save spends its time
(drawing them is a tenth of a figure's draw; rasterizing them would add an image per axes).
The process-wide effects are the font registration (the first ``_style()``, not the import):
a private family added to matplotlib's font manager, which nothing else asks for, and the
collector paused while a figure function or ``save_figure`` runs (its state restored after).
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from fahex_analysis.errors import ConfigError, EmptyWindowError
from fahex_analysis.esc_layout import esc_wide
from fahex_analysis.flightlog import FlightLog, RunId
from fahex_analysis.metrics.signals import ErrorSignals, error_signals
from fahex_analysis.report.decimate import minmax_decimate
from fahex_analysis.report.figure_memo import measured_once, report_canvas_class
from fahex_analysis.report.figure_replay import recorded, replayed

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

FloatArray = npt.NDArray[np.float64]
Case = tuple[str, str, str]  # (experiment, controller, condition)


class Window(NamedTuple):
    """A shaded window of a figure: ``label`` (a step's axis, "load", "gust"), bounds [s]."""

    label: str
    t_start_s: float
    t_end_s: float


COLUMN_WIDTH_IN = 3.5
PAGE_WIDTH_IN = 7.16
PNG_DPI = 200
# Decimation columns per inch of axes width: twice the PNG's pixels, so a 400 dpi PNG or the PDF
# at twice its printed size still shows every extreme.
DECIMATE_COLUMNS_PER_IN = 2 * PNG_DPI

WINDOW_COLORS: Mapping[str, str] = MappingProxyType(
    {"roll": "#f5d000", "pitch": "#4caf50", "yaw": "#e53935", "load": "#9e9e9e", "gust": "#42a5f5"}
)
"""Shading colour by window label prefix (yellow roll, green pitch, red yaw, as in the paper)."""

_STYLE: Mapping[RcKeyType, Any] = MappingProxyType(
    {
        "font.size": 7.0,
        "axes.titlesize": 7.0,
        "axes.labelsize": 7.0,
        "legend.fontsize": 6.0,
        "xtick.labelsize": 6.0,
        "ytick.labelsize": 6.0,
        "lines.linewidth": 0.8,
        "axes.linewidth": 0.5,
        "grid.linewidth": 0.3,
        "legend.frameon": False,
        "pdf.fonttype": 42,  # embed TrueType so text stays text in the paper
        # matplotlib 3.11's PDF backend sizes its font subsets by ps.fonttype: at the default
        # (3) every character past U+00FF (the tick labels' minus) starts a second subset of
        # the same face, embedded and cut by fontTools again (~0.1 s a figure, more for
        # mathtext's full faces). At 42 each face is one subset; the glyphs are the same.
        "ps.fonttype": 42,
        # zlib level 1: a PDF's streams (the lines' vertices, the font subsets) compress 3x
        # faster than at the default 6 for a file ~12 % larger; the content is the same.
        "pdf.compression": 1,
        "svg.hashsalt": "fahex-analysis",
        "savefig.dpi": PNG_DPI,
        "path.simplify": False,
    }
)

_CONTROLLER_LABEL = MappingProxyType({"geo": "GEO", "indi": "INDI"})
_CONTROLLER_COLOR = MappingProxyType({"geo": "#1f77b4", "indi": "#d62728"})
_AXIS_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c")
_ROTOR_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")

FIGURE_CAPTIONS: Mapping[str, str] = MappingProxyType(
    {
        "fig1_exp1": (
            "Experiment 1 (parameter uncertainty): columns GEO nominal, INDI nominal, GEO and "
            "INDI with 0.5 x c_f; rows roll and pitch reference (dashed) vs measured, yaw, "
            "position error, zoom on the +8 deg roll step. Shading: active command axis "
            "(yellow roll, green pitch, red yaw)."
        ),
        "fig2_exp2": (
            "Experiment 2 (hover disturbance rejection): columns GEO, INDI; rows attitude, "
            "position error, rotor speeds. Shading: loaded window."
        ),
        "fig3_exp3": (
            "Experiment 3 (waypoint tracking): columns no gust / gust, rows GEO / INDI; attitude "
            "reference (dashed) vs measured. Shading: gust windows."
        ),
        "fig4_exp4_50hz": (
            "Experiment 4 at 50 Hz controller rate: pitch error, roll error and position error "
            "norm, GEO vs INDI."
        ),
    }
)


class RunSeries(NamedTuple):
    """Time series of one representative run for the figures (Vicon samples, SI / degrees).

    ``t_s`` (N,) on the run clock; attitudes and errors (N, 3) in roll, pitch, yaw order;
    ``position_error_xyz_m`` = p_ref − p (N, 3); rotor speeds (M, 6) at ESC stamps ``t_rotor_s``.
    """

    run: RunId | None
    t_s: FloatArray
    attitude_rpy_deg: FloatArray
    attitude_ref_rpy_deg: FloatArray
    attitude_error_rpy_deg: FloatArray
    position_error_xyz_m: FloatArray
    t_rotor_s: FloatArray
    rotor_speed_rad_s: FloatArray

    @property
    def position_error_norm_m(self) -> FloatArray:
        """‖p_ref − p‖ per sample [m], shape (N,)."""
        return np.asarray(np.linalg.norm(self.position_error_xyz_m, axis=1), dtype=np.float64)


def _log_name(log: FlightLog) -> str:
    label = log.provenance.label()
    if label is not None:
        return label
    return log.run.stem if log.run is not None else "<flight log>"


def run_series_from_flightlog(
    log: FlightLog,
    *,
    t_start_s: float | None = None,
    t_end_s: float | None = None,
    signals: ErrorSignals | None = None,
) -> RunSeries:
    """Build a RunSeries from the metrics stage's error signals (one convention for numbers and
    plots) and the ESC table pivoted per rotor.

    The reference is the latest controller tick at or before each pose sample (no interpolation
    across a step); samples without a valid reference (before the first tick) are dropped.
    ``signals`` reuses an ``error_signals(log)`` already computed for the metrics.
    """
    name = _log_name(log)
    sig = signals if signals is not None else error_signals(log)
    keep = np.asarray(sig.valid, dtype=bool).copy()
    if t_start_s is not None:
        keep &= sig.t >= t_start_s
    if t_end_s is not None:
        keep &= sig.t <= t_end_s
    if not keep.any():
        raise EmptyWindowError(
            f"{name}: no Vicon pose sample has a reference ({sig.reference}) at or before it"
            + ("" if t_start_s is None and t_end_s is None else " inside the requested window")
        )

    def cols(*names: str) -> FloatArray:
        return np.ascontiguousarray(np.column_stack([getattr(sig, n)[keep] for n in names]))

    esc = log.esc.dropna(subset=["t", "rotor", "speed"])
    if t_start_s is not None:
        esc = esc[esc["t"] >= t_start_s]
    if t_end_s is not None:
        esc = esc[esc["t"] <= t_end_s]
    # One row per ESC stamp, NaN where a rotor lacks a sample: drawn as a gap (no fill).
    stamps, blocks = esc_wide(
        esc["t"].to_numpy(dtype=np.float64),
        esc["rotor"].to_numpy(dtype=np.float64),
        {"speed": esc["speed"].to_numpy(dtype=np.float64)},
    )
    t_rotor = np.asarray(stamps, dtype=np.float64)
    speeds = blocks["speed"]
    return RunSeries(
        run=log.run,
        t_s=np.ascontiguousarray(sig.t[keep]),
        attitude_rpy_deg=cols("roll", "pitch", "yaw"),
        attitude_ref_rpy_deg=cols("ref_roll", "ref_pitch", "ref_yaw"),
        attitude_error_rpy_deg=cols("e_roll", "e_pitch", "e_yaw"),
        position_error_xyz_m=cols("ex", "ey", "ez"),
        t_rotor_s=t_rotor,
        rotor_speed_rad_s=speeds,
    )


def representative_run(e_pos_mean_by_run: Mapping[int, float]) -> int:
    """The run whose run-level e_pos mean is closest to the median of its case (ties → lowest).

    ``e_pos_mean_by_run``: run index → run-level mean position error norm [m]; NaN runs ignored.
    """
    finite = {int(k): float(v) for k, v in e_pos_mean_by_run.items() if math.isfinite(float(v))}
    if not finite:
        raise EmptyWindowError(
            "no run has a finite run-level e_pos mean to choose a representative run from"
        )
    median = float(np.median(np.fromiter(finite.values(), dtype=np.float64)))
    return min(finite, key=lambda run: (abs(finite[run] - median), run))


# --- drawing helpers ---------------------------------------------------------------------------


# --- fonts ----------------------------------------------------------------------------------------

REPORT_FONT_FAMILY = "Fahex DejaVu Sans"
"""Private family of the report's text: DejaVu Sans cut to the glyphs figures use (below)."""

# What the figures' text can hold: printable ASCII, Latin-1 (° ± · × µ ²), Greek (mathtext's
# \theta, \phi, …), general punctuation (dashes, ‖ for a norm, primes), super/subscripts, arrows,
# the Unicode minus of tick labels and the common maths operators. A character outside it
# (a log's name in a title) falls back, glyph by glyph, to the full DejaVu Sans.
_FONT_CODEPOINTS = (
    *range(0x20, 0x7F),
    *range(0xA0, 0x100),
    *range(0x391, 0x3CA),
    *(0x3D1, 0x3D5, 0x3D6, 0x3F0, 0x3F1, 0x3F5),
    *range(0x2010, 0x2040),
    *range(0x2070, 0x20A0),
    *range(0x2190, 0x219A),
    *range(0x2200, 0x2270),
)
# The source face of each subset, as matplotlib finds it for the default text ("DejaVu Sans")
# and for mathtext's italic ("DejaVu Sans:italic"): the subset has these files' glyphs.
_FONT_FACES: tuple[tuple[Literal["normal", "italic"], str], ...] = (
    ("normal", ""),
    ("italic", " Oblique"),
)
_FONT_CACHE_VERSION = "2"


def _subset_font(source: Path, style_suffix: str, cache_dir: Path) -> Path:
    """``source`` cut to ``_FONT_CODEPOINTS`` under ``REPORT_FONT_FAMILY``, cached by content.

    Everything text layout reads is kept (OS/2 and hhea metrics, PCLT, GPOS kerning, GSUB
    ligatures, hinting, glyph names) and the head's timestamp is the source's, so the file, and
    the PDFs that embed it, are byte-identical wherever and whenever it is made.
    """
    import hashlib

    import fontTools  # type: ignore[import-untyped]
    from fontTools import subset

    data = source.read_bytes()
    key = hashlib.sha256(data)
    key.update(repr((_FONT_CODEPOINTS, fontTools.version, _FONT_CACHE_VERSION)).encode())
    target = cache_dir / f"{source.stem}-{key.hexdigest()[:16]}.ttf"
    if target.is_file():
        return target
    options = subset.Options(
        glyph_names=True,
        legacy_kern=True,
        layout_features=["*"],
        name_IDs=["*"],
        name_languages=["*"],
        notdef_outline=True,
        recalc_timestamp=False,
    )
    # PCLT holds the x-height; FFTM (FontForge's timestamps) fontTools cannot subset.
    options.drop_tables = [t for t in options.drop_tables if t != "PCLT"] + ["FFTM"]
    font = subset.load_font(str(source), options)
    subsetter = subset.Subsetter(options=options)
    subsetter.populate(unicodes=_FONT_CODEPOINTS)
    subsetter.subset(font)
    # A private family, so matplotlib's font manager tells it from the full DejaVu Sans; the
    # PostScript name (nameID 6) stays, so the PDF names its font "…+DejaVuSans" as before.
    names = font["name"]
    for record in names.names:
        if record.nameID in (1, 16):
            record.string = REPORT_FONT_FAMILY
        elif record.nameID in (3, 4):
            record.string = REPORT_FONT_FAMILY + (style_suffix or " Book")
    cache_dir.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(f"{target.name}.{os.getpid()}.partial")
    font.save(str(partial))
    os.replace(partial, target)  # atomic: a concurrent report never reads half a font
    return target


@functools.cache
def _report_font_files() -> tuple[str, ...]:
    """The cut faces' files (made or found in the cache once per process)."""
    import matplotlib
    from matplotlib import font_manager

    cache_dir = Path(matplotlib.get_cachedir()) / "fahex-report-fonts"
    files = []
    for style, suffix in _FONT_FACES:
        props = font_manager.FontProperties(family="DejaVu Sans", style=style)
        source = Path(font_manager.findfont(props, fallback_to_default=False))
        files.append(str(_subset_font(source, suffix, cache_dir)))
    return tuple(files)


def _register_report_fonts() -> str:
    """Make the cut faces known to matplotlib's font manager; returns their family name.

    Why: the PDF's Type 42 embedding subsets every font it uses with fontTools, which first
    decompiles the whole 750 kB DejaVu Sans (0.3–0.5 s a font, twice a figure or more). On a
    font of the ~400 glyphs figures can use that is a few milliseconds. The glyphs themselves
    (outlines, advances, kerning) are DejaVu Sans's, so the figures look the same. Checked on
    each use, so a font manager rebuilt since (a test may) gets them again.
    """
    from matplotlib import font_manager

    manager = font_manager.fontManager
    known = {entry.fname for entry in manager.ttflist}
    for path in _report_font_files():
        if path not in known:
            manager.addfont(path)
    return REPORT_FONT_FAMILY


@contextlib.contextmanager
def _style() -> Iterator[None]:
    import matplotlib  # local: the package import must not touch matplotlib state

    family = _register_report_fonts()
    # The subset first; a glyph it lacks comes from the full face (matplotlib's fallback).
    # mathtext ($e_\theta$) keeps the "dejavusans" set and so the full faces: the "custom" set
    # that could take the subset places sub- and superscripts by other constants (a label's
    # glyphs move by a fraction of a point), and only two figures' axis labels use it.
    fonts: dict[RcKeyType, Any] = {"font.family": [family, "DejaVu Sans"]}
    with matplotlib.rc_context({**_STYLE, **fonts}):
        yield


@contextlib.contextmanager
def _gc_paused() -> Iterator[None]:
    """No cyclic garbage collection while a figure is drawn or saved (restored after).

    Why: a figure makes 10⁵ container objects (artists, transforms, paths, Bboxes), and every
    few hundred allocations CPython's collector walks the young ones again: 80 young and 7
    older collections (50 ms) during figure 1's draw and save, none of which frees anything,
    since the figure holds all of them until it is dropped. Paused, they are walked once, after;
    counting that collection and the one that frees the figure, figures 1 and 2 take 5–9 % less
    CPU.
    """
    import gc

    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()


def _new_figure(width_in: float, height_in: float) -> Figure:
    # Agg canvas chosen here, per figure, instead of matplotlib.use() at import time; its
    # renderer lays each text string out once (``figure_memo.report_canvas_class``).
    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    report_canvas_class()(fig)
    return fig


def mpl_text(text: object) -> str:
    """A string (possibly from a log) safe for matplotlib text: ``$`` would start mathtext."""
    return str(text).replace("$", r"\$")


def window_color(label: str) -> str:
    """Shading colour for a window label (prefix match on roll/pitch/yaw/load/gust)."""
    low = label.lower()
    for prefix, color in WINDOW_COLORS.items():
        if low.startswith(prefix):
            return color
    return "#bdbdbd"


def shade_windows(ax: Axes, windows: Sequence[Window]) -> None:
    """Shade each (label, t_start_s, t_end_s) window behind the data."""
    for label, t0, t1 in windows:
        ax.axvspan(t0, t1, color=window_color(label), alpha=0.25, linewidth=0, zorder=0)


def _no_data(ax: Axes, what: str) -> None:
    ax.text(
        0.5,
        0.5,
        f"no data\n{mpl_text(what)}",
        ha="center",
        va="center",
        transform=ax.transAxes,
        color="0.4",
    )
    ax.set_xticks([])
    ax.set_yticks([])


def min_span(ax: Axes, span: float) -> None:
    """Widen the y range to at least ``span``, so float noise (1e-15) is not shown full scale."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - 0.5 * span, mid + 0.5 * span)


def _columns(width_in: float, ncols: int, decimate: bool) -> int | None:
    """Decimation columns of one axes of ``ncols`` across ``width_in`` (None: no thinning)."""
    return max(1, int(width_in / ncols * DECIMATE_COLUMNS_PER_IN)) if decimate else None


def _line(ax: Axes, x: npt.ArrayLike, y: npt.ArrayLike, columns: int | None, **kw: Any) -> None:
    """``ax.plot(x, y, **kw)`` of the line thinned to ``columns`` min/max columns (None: as is)."""
    if columns is not None:
        x, y = minmax_decimate(x, y, columns)
    ax.plot(x, y, **kw)


def _case_title(case: Case) -> str:
    _, ctrl, cond = case
    return f"{_CONTROLLER_LABEL.get(ctrl, ctrl.upper())} {cond}"


def _plot_attitude(
    ax: Axes, s: RunSeries, axes_idx: Sequence[int], legend: bool, columns: int | None
) -> None:
    names = ("roll", "pitch", "yaw")
    for i in axes_idx:
        _line(ax, s.t_s, s.attitude_rpy_deg[:, i], columns, color=_AXIS_COLORS[i], label=names[i])
        _line(
            ax,
            s.t_s,
            s.attitude_ref_rpy_deg[:, i],
            columns,
            color=_AXIS_COLORS[i],
            linestyle="--",
            linewidth=0.6,
            label=f"{names[i]} ref",
        )
    min_span(ax, 1.0)
    if legend:
        ax.legend(loc="upper right", ncol=2)


def _plot_position_error(ax: Axes, s: RunSeries, legend: bool, columns: int | None) -> None:
    for i, name in enumerate(("x", "y", "z")):
        _line(
            ax,
            s.t_s,
            s.position_error_xyz_m[:, i],
            columns,
            color=_AXIS_COLORS[i],
            label=f"e_{name}",
        )
    min_span(ax, 0.01)
    if legend:
        ax.legend(loc="upper right", ncol=3)


def _plus_step_time(
    s: RunSeries, windows: Sequence[Window], threshold_deg: float = 4.0
) -> float | None:
    """Start of the first positive roll step: last near-zero reference before it crosses +4°."""
    roll_ref = s.attitude_ref_rpy_deg[:, 0]
    mask = np.ones_like(roll_ref, dtype=bool)
    roll_windows = [(t0, t1) for label, t0, t1 in windows if label.lower().startswith("roll")]
    if roll_windows:
        t0, t1 = roll_windows[0]
        mask = (s.t_s >= t0) & (s.t_s <= t1)
    crossing = np.flatnonzero(mask & (roll_ref >= threshold_deg))
    if crossing.size == 0:
        return None
    k = int(crossing[0])
    quiet = np.flatnonzero(np.abs(roll_ref[:k]) <= 0.05 * threshold_deg)
    return float(s.t_s[quiet[-1]]) if quiet.size else float(s.t_s[k])


# --- the paper's figures -----------------------------------------------------------------------


def figure_exp1(
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]] | None = None,
    *,
    zoom_s: tuple[float, float] = (-0.25, 1.5),
    decimate: bool = True,
) -> Figure:
    """Figure 1: 4 columns (GEO/INDI × nominal/cf0.5) × 4 rows; ``zoom_s`` around the +8° step."""
    wins = windows or {}
    columns = _columns(PAGE_WIDTH_IN, 4, decimate)
    cases: list[Case] = [
        ("exp1", "geo", "nominal"),
        ("exp1", "indi", "nominal"),
        ("exp1", "geo", "cf0.5"),
        ("exp1", "indi", "cf0.5"),
    ]
    titles = ("GEO nominal", "INDI nominal", "GEO 0.5× c_f", "INDI 0.5× c_f")
    with _gc_paused(), _style():
        fig = _new_figure(PAGE_WIDTH_IN, 6.2)
        axs = fig.subplots(4, 4, squeeze=False)
        for col, (case, title) in enumerate(zip(cases, titles, strict=True)):
            s = series.get(case)
            axs[0, col].set_title(title)
            if s is None:
                for row in range(4):
                    _no_data(axs[row, col], _case_title(case))
                continue
            w = wins.get(case, ())
            legend = col == 0
            _plot_attitude(axs[0, col], s, (0, 1), legend, columns)
            _plot_attitude(axs[1, col], s, (2,), legend, columns)
            _plot_position_error(axs[2, col], s, legend, columns)
            for row in range(3):
                shade_windows(axs[row, col], w)
                if row:
                    axs[row, col].sharex(axs[0, col])
            t_step = _plus_step_time(s, w)
            zoom = axs[3, col]
            if t_step is None:
                _no_data(zoom, "no +8° roll step")
            else:
                lo, hi = t_step + zoom_s[0], t_step + zoom_s[1]
                sel = (s.t_s >= lo) & (s.t_s <= hi)
                _line(
                    zoom,
                    s.t_s[sel],
                    s.attitude_rpy_deg[sel, 0],
                    columns,
                    color=_AXIS_COLORS[0],
                    label="roll",
                )
                _line(
                    zoom,
                    s.t_s[sel],
                    s.attitude_ref_rpy_deg[sel, 0],
                    columns,
                    color=_AXIS_COLORS[0],
                    linestyle="--",
                    linewidth=0.6,
                    label="roll ref",
                )
                shade_windows(zoom, w)
                zoom.set_xlim(lo, hi)
                if legend:
                    zoom.legend(loc="lower right")
            zoom.set_xlabel("t [s]")
        for row, label in enumerate(
            ("roll, pitch [deg]", "yaw [deg]", "pos. error [m]", "roll (zoom) [deg]")
        ):
            axs[row, 0].set_ylabel(label)
        for ax in axs.flat:
            ax.grid(True)
    return fig


def figure_exp2(
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]] | None = None,
    *,
    decimate: bool = True,
) -> Figure:
    """Figure 2: columns GEO, INDI × rows attitude, position error, rotor speeds; load shaded."""
    wins = windows or {}
    columns = _columns(PAGE_WIDTH_IN, 2, decimate)
    with _gc_paused(), _style():
        fig = _new_figure(PAGE_WIDTH_IN, 4.6)
        axs = fig.subplots(3, 2, squeeze=False, sharex="col")
        for col, ctrl in enumerate(("geo", "indi")):
            case: Case = ("exp2", ctrl, "nominal")
            s = series.get(case)
            axs[0, col].set_title(_CONTROLLER_LABEL[ctrl])
            if s is None:
                for row in range(3):
                    _no_data(axs[row, col], _case_title(case))
                continue
            legend = col == 0
            _plot_attitude(axs[0, col], s, (0, 1, 2), legend, columns)
            _plot_position_error(axs[1, col], s, legend, columns)
            if s.t_rotor_s.size:
                for i in range(6):
                    _line(
                        axs[2, col],
                        s.t_rotor_s,
                        s.rotor_speed_rad_s[:, i],
                        columns,
                        color=_ROTOR_COLORS[i],
                        linewidth=0.6,
                        label=f"{i + 1}",
                    )
                min_span(axs[2, col], 10.0)
                if legend:
                    axs[2, col].legend(loc="upper right", ncol=6, title="rotor")
            else:
                _no_data(axs[2, col], "no ESC telemetry")
            for row in range(3):
                shade_windows(axs[row, col], wins.get(case, ()))
            axs[2, col].set_xlabel("t [s]")
        for row, label in enumerate(("attitude [deg]", "pos. error [m]", "rotor speed [rad/s]")):
            axs[row, 0].set_ylabel(label)
        for ax in axs.flat:
            ax.grid(True)
    return fig


def figure_exp3(
    series: Mapping[Case, RunSeries],
    windows: Mapping[Case, Sequence[Window]] | None = None,
    *,
    decimate: bool = True,
) -> Figure:
    """Figure 3: 2 × 2 (columns no gust / gust, rows GEO / INDI), attitude ref vs measured."""
    wins = windows or {}
    columns = _columns(PAGE_WIDTH_IN, 2, decimate)
    with _gc_paused(), _style():
        fig = _new_figure(PAGE_WIDTH_IN, 3.6)
        axs = fig.subplots(2, 2, squeeze=False, sharey=True)
        for row, ctrl in enumerate(("geo", "indi")):
            for col, cond in enumerate(("nominal", "gust")):
                case: Case = ("exp3", ctrl, cond)
                ax = axs[row, col]
                gust = "no gust" if cond == "nominal" else "gust"
                ax.set_title(f"{_CONTROLLER_LABEL[ctrl]}, {gust}")
                s = series.get(case)
                if s is None:
                    _no_data(ax, _case_title(case))
                    continue
                _plot_attitude(ax, s, (0, 1, 2), row == 0 and col == 0, columns)
                shade_windows(ax, wins.get(case, ()))
                ax.grid(True)
            axs[row, 0].set_ylabel("attitude [deg]")
        for col in range(2):
            axs[1, col].set_xlabel("t [s]")
    return fig


def figure_exp4(
    series: Mapping[Case, RunSeries], *, condition: str = "50hz", decimate: bool = True
) -> Figure:
    """Figure 4: pitch error, roll error, position error norm at ``condition``, GEO vs INDI."""
    columns = _columns(COLUMN_WIDTH_IN, 1, decimate)
    with _gc_paused(), _style():
        fig = _new_figure(COLUMN_WIDTH_IN, 4.0)
        axs = fig.subplots(3, 1, squeeze=False, sharex=True)[:, 0]
        present = False
        for ctrl in ("geo", "indi"):
            s = series.get(("exp4", ctrl, condition))
            if s is None:
                continue
            present = True
            kw = {"color": _CONTROLLER_COLOR[ctrl], "label": _CONTROLLER_LABEL[ctrl]}
            _line(axs[0], s.t_s, s.attitude_error_rpy_deg[:, 1], columns, **kw)
            _line(axs[1], s.t_s, s.attitude_error_rpy_deg[:, 0], columns, **kw)
            _line(axs[2], s.t_s, s.position_error_norm_m, columns, **kw)
        if not present:
            for ax in axs:
                _no_data(ax, f"exp4 {condition}")
        else:
            for ax, span in zip(axs, (1.0, 1.0, 0.01), strict=True):
                min_span(ax, span)
            axs[0].legend(loc="upper right", ncol=2)
        axs[0].set_title(f"controller rate {mpl_text(condition.removesuffix('hz'))} Hz")
        for ax, label in zip(
            axs, ("$e_\\theta$ [deg]", "$e_\\phi$ [deg]", "$\\|e_p\\|$ [m]"), strict=True
        ):
            ax.set_ylabel(label)
            ax.grid(True)
        axs[2].set_xlabel("t [s]")
    return fig


# --- beyond the paper ---------------------------------------------------------------------------

_W_CMD = tuple(f"w_cmd_{i}" for i in range(1, 7))
_WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")


def _require(frame: pd.DataFrame, columns: Sequence[str], what: str) -> None:
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        have = ", ".join(map(str, frame.columns))
        raise ConfigError(f"{what} lacks column(s) {', '.join(missing)}; has {have}")
    if frame.empty:
        raise EmptyWindowError(f"{what} has no rows to plot")


def figure_replay_residual(
    logged: pd.DataFrame,
    recomputed: pd.DataFrame,
    *,
    title: str | None = None,
    decimate: bool = True,
) -> Figure:
    """Logged vs recomputed rotor command per rotor (frames with t, w_cmd_1..6 [rad/s]).

    Each panel's title gives the RMS of recomputed − logged, matched to the nearest logged tick.
    """
    cols = ["t", *_W_CMD]
    _require(logged, cols, "logged command frame")
    _require(recomputed, cols, "recomputed command frame")
    a = logged[cols].astype("float64").sort_values("t", kind="stable")
    b = recomputed[cols].astype("float64").sort_values("t", kind="stable")
    matched = pd.merge_asof(a, b, on="t", direction="nearest", suffixes=("_log", "_rep"))
    columns = _columns(PAGE_WIDTH_IN, 2, decimate)
    with _gc_paused(), _style():
        fig = _new_figure(PAGE_WIDTH_IN, 4.2)
        axs = fig.subplots(3, 2, squeeze=False, sharex=True)
        for i, col in enumerate(_W_CMD):
            ax = axs[i // 2, i % 2]
            diff = matched[f"{col}_rep"] - matched[f"{col}_log"]
            values = diff.to_numpy(dtype=np.float64)
            values = values[np.isfinite(values)]  # all-NaN (no ESC telemetry): rms NaN, quietly
            rms = float(np.sqrt(np.mean(np.square(values)))) if values.size else float("nan")
            _line(ax, a["t"], a[col], columns, color="0.2", label="logged")
            _line(
                ax,
                b["t"],
                b[col],
                columns,
                color="#d62728",
                linestyle="--",
                linewidth=0.6,
                label="recomputed",
            )
            ax.set_title(f"rotor {i + 1}: RMS residual {rms:.3g} rad/s")
            ax.grid(True)
            if i == 0:
                ax.legend(loc="upper right", ncol=2)
        for row in range(3):
            axs[row, 0].set_ylabel("$w_{cmd}$ [rad/s]")
        for col_i in range(2):
            axs[2, col_i].set_xlabel("t [s]")
        if title:
            fig.suptitle(mpl_text(title))
    return fig


def figure_disturbance(
    wrench: pd.DataFrame,
    windows: Sequence[Window] = (),
    *,
    load_force_n: float = 4.905,
    load_moment_nm: float = 0.638,
    title: str | None = None,
    decimate: bool = True,
) -> Figure:
    """Estimated disturbance wrench (t, fx, fy, fz [N], mx, my, mz [N·m]) vs the known load.

    Dashed lines at ±``load_force_n`` and ±``load_moment_nm`` (experiment 2: 0.5 kg on a string,
    4.905 N, 0.638 N·m); ``windows`` shaded (e.g. the loaded window).
    """
    _require(wrench, ["t", *_WRENCH], "disturbance wrench frame")
    w = wrench[["t", *_WRENCH]].astype("float64").sort_values("t", kind="stable")
    columns = _columns(COLUMN_WIDTH_IN, 1, decimate)
    with _gc_paused(), _style():
        fig = _new_figure(COLUMN_WIDTH_IN, 3.4)
        axs = fig.subplots(2, 1, squeeze=False, sharex=True)[:, 0]
        for i, name in enumerate(_WRENCH[:3]):
            _line(axs[0], w["t"], w[name], columns, color=_AXIS_COLORS[i], label=name)
        for i, name in enumerate(_WRENCH[3:]):
            _line(axs[1], w["t"], w[name], columns, color=_AXIS_COLORS[i], label=name)
        for ax, ref, unit in ((axs[0], load_force_n, "N"), (axs[1], load_moment_nm, "N·m")):
            for sign in (1.0, -1.0):
                ax.axhline(
                    sign * ref,
                    color="k",
                    linestyle=":",
                    linewidth=0.6,
                    label=f"known load ±{ref:g} {unit}" if sign > 0 else None,
                )
            shade_windows(ax, windows)
            ax.legend(loc="upper right", ncol=4)
            ax.grid(True)
        axs[0].set_ylabel("force [N]")
        axs[1].set_ylabel("moment [N·m]")
        axs[1].set_xlabel("t [s]")
        if title:
            axs[0].set_title(mpl_text(title))
    return fig


# --- saving -------------------------------------------------------------------------------------


def _lay_out(fig: Figure, dpi: float) -> None:
    """Run ``fig``'s layout engine once, measuring text as the PNG at ``dpi`` is drawn (Agg).

    The same layout savefig's own pass makes for the PNG, so the PNG is the one plain savefig
    writes; the PDF takes it too (figure fractions: sub-point differences from laying it out
    with the PDF's 72 dpi metrics, which moved the PNG's axes by a pixel or two).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    engine = fig.get_layout_engine()
    if engine is None:
        return
    canvas, old_dpi = fig.canvas, fig.dpi
    # The engine measures text with the canvas's renderer at fig.dpi. The figure's own Agg
    # canvas is kept, so the PNG's draw reuses that renderer (and the text measured on it).
    if not isinstance(canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    # Each axes back in its grid cell, where a fresh figure has it: the engine starts from the
    # axes' places, and from its own last result it lands 1e-16 away, which a second save's
    # PDF (drawn from the PNG's pixels) showed in a last digit.
    for ax in fig.axes:
        spec = ax.get_subplotspec()
        if spec is not None:
            ax._set_position(spec.get_position(fig))  # type: ignore[attr-defined]
    fig.dpi = dpi
    try:
        engine.execute(fig)
    finally:
        fig.set_canvas(canvas)
        fig.dpi = old_dpi


@contextlib.contextmanager
def _ticks_fixed(fig: Figure) -> Iterator[None]:
    """Hold every axis's major ticks and labels as they are now, for the draws inside.

    Each draw asks the locator and the formatter again (an axis's ticks are recomputed three
    or four times per file); once the layout is done they cannot change, so the PDF and the PNG
    take them as fixed lists, the same values and strings. The originals come back afterwards.
    """
    from matplotlib.axis import Ticker
    from matplotlib.ticker import FixedFormatter, FixedLocator, Formatter, Locator

    saved: list[tuple[Ticker, Locator | None, Formatter | None]] = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            ticker = axis.major  # shared axes share one Ticker: freeze it once
            if ticker.formatter is None or any(ticker is held for held, _, _ in saved):
                continue
            locs = [float(v) for v in axis.get_majorticklocs()]
            formatter = FixedFormatter(ticker.formatter.format_ticks(locs))
            formatter.set_offset_string(ticker.formatter.get_offset())
            formatter.set_axis(axis)
            locator = FixedLocator(locs)
            locator.set_axis(axis)
            saved.append((ticker, ticker.locator, ticker.formatter))
            ticker.locator, ticker.formatter = locator, formatter
    try:
        yield
    finally:
        for ticker, old_locator, old_formatter in saved:
            ticker.locator, ticker.formatter = old_locator, old_formatter  # type: ignore[assignment]


def save_figure(
    fig: Figure, directory: Path, stem: str, *, dpi: int = PNG_DPI
) -> tuple[Path, Path]:
    """Write ``stem.pdf`` and ``stem.png`` into ``directory``; byte-identical across runs."""
    directory.mkdir(parents=True, exist_ok=True)
    pdf, png = directory / f"{stem}.pdf", directory / f"{stem}.png"
    with _gc_paused(), _style(), measured_once(fig) as cover_new_texts:
        # savefig with a layout engine draws the whole figure once more (renderer disabled)
        # just to lay it out, for each file. Laying out once here, as the PNG is measured, and
        # saving with no engine draws each file once; the PDF keeps the PNG's layout.
        engine = fig.get_layout_engine()
        _lay_out(fig, dpi)
        fig.set_layout_engine(None)
        try:
            with _ticks_fixed(fig):
                cover_new_texts()
                # zlib level 3: the PNG encodes in ~0.6x the time of the default 6, ~9 %
                # larger; the pixels are the same.
                with recorded(fig, dpi) as png_draw:
                    fig.savefig(
                        png,
                        format="png",
                        dpi=dpi,
                        metadata={"Software": None},
                        pil_kwargs={"compress_level": 3},
                    )
                # The PDF makes the PNG draw's renderer calls again, in points
                # (``figure_replay``): the figure's artists are walked once.
                with replayed(fig, png_draw):
                    fig.savefig(pdf, format="pdf", metadata={"CreationDate": None, "ModDate": None})
        finally:
            fig.set_layout_engine(engine)
    return pdf, png
