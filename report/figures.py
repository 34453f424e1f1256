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
(ticks, text, layout) and the PDF's font subsets, not the lines: ``save_figure`` lays a figure
out once and draws each file once (``benchmarks/bench_figures.py`` times each figure).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from fahex_analysis.errors import ConfigError, EmptyWindowError
from fahex_analysis.flightlog import FlightLog, RunId
from fahex_analysis.metrics.signals import ErrorSignals, error_signals
from fahex_analysis.report.decimate import minmax_decimate

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

FloatArray = npt.NDArray[np.float64]
Case = tuple[str, str, str]  # (experiment, controller, condition)
Window = tuple[str, float, float]  # (label, t_start_s, t_end_s)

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
    if log.provenance.sources and "path" in log.provenance.sources[0]:
        return str(log.provenance.sources[0]["path"])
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
            f"{name}: no Vicon pose sample has a controller reference at or before it"
            + ("" if t_start_s is None and t_end_s is None else " inside the requested window")
        )

    def cols(*names: str) -> FloatArray:
        return np.ascontiguousarray(np.column_stack([getattr(sig, n)[keep] for n in names]))

    esc = log.esc.dropna(subset=["t", "rotor", "speed"])
    if t_start_s is not None:
        esc = esc[esc["t"] >= t_start_s]
    if t_end_s is not None:
        esc = esc[esc["t"] <= t_end_s]
    if esc.empty:
        t_rotor = np.zeros(0, dtype=np.float64)
        speeds = np.zeros((0, 6), dtype=np.float64)
    else:
        wide = esc.pivot_table(index="t", columns="rotor", values="speed", aggfunc="last")
        wide = wide.reindex(columns=[1, 2, 3, 4, 5, 6]).sort_index()
        t_rotor = wide.index.to_numpy(dtype=np.float64)
        speeds = wide.to_numpy(dtype=np.float64)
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


@contextlib.contextmanager
def _style() -> Iterator[None]:
    import matplotlib  # local: the package import must not touch matplotlib state

    with matplotlib.rc_context(dict(_STYLE)):
        yield


def _new_figure(width_in: float, height_in: float) -> Figure:
    # Agg canvas chosen here, per figure, instead of matplotlib.use() at import time.
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(width_in, height_in), layout="constrained")
    FigureCanvasAgg(fig)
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
    with _style():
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
    with _style():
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
    with _style():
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
    with _style():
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
    with _style():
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
    with _style():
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


def _lay_out_for_pdf(fig: Figure) -> None:
    """Run ``fig``'s layout engine once, measuring text as the PDF backend does (72 dpi)."""
    from matplotlib.backends.backend_pdf import FigureCanvasPdf

    engine = fig.get_layout_engine()
    if engine is None:
        return
    canvas, dpi = fig.canvas, fig.dpi
    # The engine asks the figure's canvas for a renderer: with a PDF canvas it gets the PDF
    # renderer savefig would use, so the layout is the one savefig's own pass would make.
    FigureCanvasPdf(fig)
    try:
        engine.execute(fig)
    finally:
        fig.set_canvas(canvas)
        fig.dpi = dpi


def save_figure(
    fig: Figure, directory: Path, stem: str, *, dpi: int = PNG_DPI
) -> tuple[Path, Path]:
    """Write ``stem.pdf`` and ``stem.png`` into ``directory``; byte-identical across runs."""
    directory.mkdir(parents=True, exist_ok=True)
    pdf, png = directory / f"{stem}.pdf", directory / f"{stem}.png"
    with _style():
        # savefig with a layout engine draws the whole figure once more (renderer disabled)
        # just to lay it out, for each file. Laying out once here and saving with no engine
        # draws each file once; the PNG keeps the PDF's layout (in inches, so it holds at any
        # dpi) instead of measuring its text again.
        engine = fig.get_layout_engine()
        _lay_out_for_pdf(fig)
        fig.set_layout_engine(None)
        try:
            fig.savefig(pdf, format="pdf", metadata={"CreationDate": None, "ModDate": None})
            fig.savefig(png, format="png", dpi=dpi, metadata={"Software": None})
        finally:
            fig.set_layout_engine(engine)
    return pdf, png
