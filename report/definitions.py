"""The metric and statistic definitions the report states, keyed by the metrics.csv identifiers.

One place for the wording: captions, report.tex, index.html and metrics.json all read it, so the
published definition and the machine-readable ``definition`` id never drift apart. The ids point
into ``docs/metrics.md`` and come from the metrics stage (one source).
"""

from __future__ import annotations

from typing import NamedTuple

from fahex_analysis.metrics.campaign import CSV_COLUMNS, DEFINITIONS

METRICS_COLUMNS: tuple[str, ...] = tuple(CSV_COLUMNS)
"""The metrics.csv columns, in their contractual order (docs/report.md#metrics-csv)."""

KEY_COLUMNS: tuple[str, ...] = METRICS_COLUMNS[:5]
"""The columns that identify one number: (experiment, controller, condition, metric, statistic)."""


class Definition(NamedTuple):
    """A stated definition: stable id, unit and one sentence of plain text."""

    id: str
    unit: str
    text: str


METRIC_DEFINITIONS: dict[str, Definition] = {
    "dx": Definition(
        DEFINITIONS["dx"],
        "m",
        "|Δx|: absolute x component of the position error e_p = p_ref − p (world frame, Vicon).",
    ),
    "dy": Definition(
        DEFINITIONS["dy"],
        "m",
        "|Δy|: absolute y component of the position error e_p = p_ref − p (world frame, Vicon).",
    ),
    "dz": Definition(
        DEFINITIONS["dz"],
        "m",
        "|Δz|: absolute z component of the position error e_p = p_ref − p (world frame, Vicon).",
    ),
    "e_roll": Definition(
        DEFINITIONS["e_roll"],
        "deg",
        "|e_φ|: absolute roll of the attitude error q_ref ⊗ q⁻¹ as intrinsic ZYX Euler angles.",
    ),
    "e_pitch": Definition(
        DEFINITIONS["e_pitch"],
        "deg",
        "|e_θ|: absolute pitch of the attitude error q_ref ⊗ q⁻¹ as intrinsic ZYX Euler angles.",
    ),
    "e_yaw": Definition(
        DEFINITIONS["e_yaw"],
        "deg",
        "|e_ψ|: absolute yaw of the attitude error q_ref ⊗ q⁻¹ as intrinsic ZYX Euler angles.",
    ),
    "e_lon": Definition(
        DEFINITIONS["e_lon"],
        "deg",
        "Longitudinal attitude error √(e_φ² + e_θ²), yaw excluded (exp. 5: angle error).",
    ),
    "e_pos": Definition(
        DEFINITIONS["e_pos"],
        "m",
        "Position error norm ‖e_p‖ = ‖p_ref − p‖.",
    ),
    "rise_roll": Definition(
        DEFINITIONS["rise_roll"],
        "s",
        "Roll rise time: 10 % to 90 % of each setpoint roll step of at least 2°, mean over steps.",
    ),
}

STATISTIC_DEFINITIONS: dict[str, Definition] = {
    "mean": Definition(
        DEFINITIONS["mean"],
        "",
        "Mean over runs of each run's mean of the absolute signal over its evaluation window.",
    ),
    "peak": Definition(
        DEFINITIONS["peak"],
        "",
        "Mean over runs of each run's maximum of the absolute signal over its evaluation window.",
    ),
    "pooled_mean": Definition(
        DEFINITIONS["pooled_mean"],
        "",
        "Mean of the per-sample values of all runs of the case, pooled.",
    ),
    "pooled_std": Definition(
        DEFINITIONS["pooled_std"],
        "",
        "Standard deviation (ddof = 1) of the per-sample values of all runs, pooled.",
    ),
    "run_mean": Definition(
        DEFINITIONS["run_mean"],
        "",
        "Mean across runs of each run's mean.",
    ),
    "run_std": Definition(
        DEFINITIONS["run_std"],
        "",
        "Standard deviation (ddof = 1) across runs of each run's mean.",
    ),
    "not_reached": Definition(
        DEFINITIONS["not_reached"],
        "",
        "Number of roll steps of the case whose response never reached 90 % of the step.",
    ),
}

REPRESENTATIVE_RUN_RULE = (
    "Representative run: the run whose run-level mean position error norm is closest to the "
    "median over the runs of its case (ties: lowest run index)."
)
