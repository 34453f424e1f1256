"""Replay: run GEO and INDI open-loop on a recorded log."""

from fahex_analysis.replay.disturbance import (
    DetectedWindow,
    DisturbanceWrench,
    detect_windows,
    disturbance_wrench,
)
from fahex_analysis.replay.engine import ControllerReplay, ReplayResult, replay
from fahex_analysis.replay.residuals import Divergence, ResidualReport, residual_report

__all__ = [
    "ControllerReplay",
    "DetectedWindow",
    "DisturbanceWrench",
    "Divergence",
    "ReplayResult",
    "ResidualReport",
    "detect_windows",
    "disturbance_wrench",
    "replay",
    "residual_report",
]
