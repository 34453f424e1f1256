"""The controllers: shared reference model and error controller, GEO and INDI inversions."""

from fahex_analysis.control.controller import (
    ControllerInputs,
    ControllerOutput,
    ControllerState,
    controller_step,
    evaluate_log,
    initial_state,
)
from fahex_analysis.control.law import ModelArrays
from fahex_analysis.control.params import (
    ControllerKind,
    ControllerParams,
    FilterParams,
    Gains,
    ReferenceParams,
    default_params,
)

__all__ = [
    "ControllerInputs",
    "ControllerKind",
    "ControllerOutput",
    "ControllerParams",
    "ControllerState",
    "FilterParams",
    "Gains",
    "ModelArrays",
    "ReferenceParams",
    "controller_step",
    "default_params",
    "evaluate_log",
    "initial_state",
]
