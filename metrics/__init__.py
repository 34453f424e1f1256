"""Metrics: error signals, windows and statistics over runs (docs/metrics.md).

Pipeline for the report stage::

    signals = error_signals(log)                       # per-sample e_p, attitude errors (plots)
    rm = run_metrics(log, signals=signals)             # RunMetrics over the evaluation window
    campaign = CampaignMetrics.from_runs([rm, ...])
    campaign.to_pandas()           # metrics.csv (CSV_COLUMNS)
    campaign.runs_to_pandas()      # per-run table (RUN_COLUMNS)
    campaign.windows_to_pandas()   # evaluation/step/load/gust windows for figure shading
    campaign.compare()             # GEO vs INDI with 95 % CIs (COMPARE_COLUMNS)
    campaign.to_json_dict()        # metrics.json body

Modules: ``signals`` (error signals, conventions), ``windows`` (Window and window finders),
``run_stats`` (RunMetrics), ``campaign`` (CampaignMetrics), ``compare`` (CIs).
"""

from fahex_analysis.metrics.campaign import (
    CSV_COLUMNS,
    DEFINITIONS,
    METRIC_UNITS,
    METRICS,
    STATISTICS,
    WINDOW_COLUMNS,
    CampaignMetrics,
    campaign_metrics,
)
from fahex_analysis.metrics.compare import (
    COMPARE_COLUMNS,
    bootstrap_interval,
    compare_controllers,
    welch_interval,
)
from fahex_analysis.metrics.run_stats import (
    MIN_WINDOW_SAMPLES,
    RUN_COLUMNS,
    RollStep,
    RunMetrics,
    SignalStats,
    run_metrics,
    runs_to_pandas,
)
from fahex_analysis.metrics.signals import (
    SIGNAL_NAMES,
    SIGNAL_UNITS,
    ErrorSignals,
    ReferenceSource,
    error_signals,
    euler_zyx_deg,
    quat_multiply_wxyz,
    reference_source,
    rotation_from_wxyz,
    wrap_deg,
)
from fahex_analysis.metrics.windows import (
    Axis,
    SetpointStep,
    TimeInterval,
    Window,
    WindowKind,
    evaluation_window,
    gust_windows,
    load_windows,
    setpoint_steps,
    step_windows,
)

__all__ = [
    "COMPARE_COLUMNS",
    "CSV_COLUMNS",
    "DEFINITIONS",
    "METRICS",
    "METRIC_UNITS",
    "MIN_WINDOW_SAMPLES",
    "RUN_COLUMNS",
    "SIGNAL_NAMES",
    "SIGNAL_UNITS",
    "STATISTICS",
    "WINDOW_COLUMNS",
    "Axis",
    "CampaignMetrics",
    "ErrorSignals",
    "ReferenceSource",
    "RollStep",
    "RunMetrics",
    "SetpointStep",
    "SignalStats",
    "TimeInterval",
    "Window",
    "WindowKind",
    "bootstrap_interval",
    "campaign_metrics",
    "compare_controllers",
    "error_signals",
    "euler_zyx_deg",
    "evaluation_window",
    "gust_windows",
    "load_windows",
    "quat_multiply_wxyz",
    "reference_source",
    "rotation_from_wxyz",
    "run_metrics",
    "runs_to_pandas",
    "setpoint_steps",
    "step_windows",
    "welch_interval",
    "wrap_deg",
]
