"""Replay GEO and/or INDI open-loop over a recorded log (docs/control.md#replay).

``replay(flightlog, "both")`` rebuilds the inputs at every controller tick (``inputs``), runs the
vectorised ``evaluate_log`` for each controller with the parameters the flight used (or the
overrides given) and returns a typed ``ReplayResult``. On the logged ticks the logged reference
is used, so the flown controller's command is reproduced exactly; with another ``rate_hz`` the
ticks are resampled and the reference model is run over the setpoints instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from fahex_analysis.control import (
    ControllerInputs,
    ControllerKind,
    ControllerOutput,
    ControllerParams,
    FilterParams,
    Gains,
    ModelArrays,
    default_params,
    evaluate_log,
)
from fahex_analysis.control.params import CONTROLLER_KINDS
from fahex_analysis.control.reference import Reference
from fahex_analysis.errors import ConfigError
from fahex_analysis.flightlog import FlightLog, RunId
from fahex_analysis.replay.inputs import (
    U_COLUMNS,
    W_CMD_COLUMNS,
    LogSamples,
    TickInputs,
    inputs_at,
    logged_commands,
    logged_reference,
    tick_times,
)
from fahex_analysis.vehicle import ControlModel, VehicleConfig, load_vehicle_config

Array = NDArray[np.float64]
ControllerChoice = Literal["geo", "indi", "both"]
ReferenceSource = Literal["logged", "model"]
_ROTOR_BLOCKS = ("w_cmd", "u", "nu")


@dataclass(frozen=True)
class ControllerReplay:
    """One controller recomputed over the ticks: its parameters and outputs (T, ...)."""

    controller: ControllerKind
    params: ControllerParams
    model: ModelArrays
    output: ControllerOutput
    reference_source: ReferenceSource

    def to_pandas(self, t: Array) -> pd.DataFrame:
        """Columns t, controller, w_cmd_1..6 [rad/s], u_1..6 [rad²/s²], nu_1..6, saturated."""
        data: dict[str, object] = {"t": t, "controller": self.controller}
        for block in _ROTOR_BLOCKS:
            values = getattr(self.output, block)
            for j in range(6):
                data[f"{block}_{j + 1}"] = np.ascontiguousarray(values[:, j])
        data["saturated"] = np.asarray(self.output.saturated, dtype=bool)
        return pd.DataFrame(data)


@dataclass(frozen=True)
class ReplayResult:
    """A replay of one log: the ticks, the inputs used, the logged commands, each controller."""

    run: RunId | None
    label: str  # the log's name for messages
    flown: ControllerKind | None  # the controller that flew, when the log says
    t: Array  # (T,) tick times [s]
    ticks_logged: bool  # the ticks are the logged controller ticks (no resampling)
    ticks: TickInputs
    reference: Reference | None  # the logged reference at the ticks, when used
    logged_w_cmd: Array | None  # (T, 6) logged commands held at the ticks [rad/s]
    logged_u: Array | None  # (T, 6) logged unclipped inputs u = w|w| held at the ticks
    controllers: tuple[ControllerReplay, ...]

    @property
    def inputs(self) -> ControllerInputs:
        """The rebuilt controller inputs (T, ...)."""
        return self.ticks.inputs

    def get(self, controller: str) -> ControllerReplay:
        """The replay of ``controller``; ConfigError when it was not replayed."""
        for c in self.controllers:
            if c.controller == controller:
                return c
        have = ", ".join(c.controller for c in self.controllers)
        raise ConfigError(f"{self.label}: controller '{controller}' was not replayed ({have})")

    def to_pandas(self) -> pd.DataFrame:
        """Long form, one row per (controller, tick): t, controller, w_cmd_*, u_*, nu_*."""
        return pd.concat([c.to_pandas(self.t) for c in self.controllers], ignore_index=True)


def resolve_cf_scale(flightlog: FlightLog) -> float:
    """The c_f scale the run's controllers used: metadata ``cf_scale``, else condition cf0.5."""
    raw = flightlog.provenance.metadata.get("cf_scale")
    if raw is not None:
        try:
            value = float(raw)
        except ValueError as exc:
            raise ConfigError(f"metadata cf_scale is not a number: {raw!r}") from exc
        if not value > 0:
            raise ConfigError(f"metadata cf_scale must be positive, got {raw!r}")
        return value
    if flightlog.run is not None and flightlog.run.condition.startswith("cf"):
        try:
            return float(flightlog.run.condition.removeprefix("cf"))
        except ValueError:
            pass
    return 1.0


def flown_controller(flightlog: FlightLog) -> ControllerKind | None:
    """The controller that flew: the run identity, else the controller table's name column."""
    if flightlog.run is not None and flightlog.run.controller in CONTROLLER_KINDS:
        return flightlog.run.controller
    ctrl = flightlog.controller
    if len(ctrl) and "controller" in ctrl.columns:
        name = str(ctrl["controller"].iloc[0])
        if name in CONTROLLER_KINDS:
            return name
    return None


def _kinds(choice: str) -> tuple[ControllerKind, ...]:
    if choice == "both":
        return CONTROLLER_KINDS
    if choice in CONTROLLER_KINDS:
        return (choice,)
    raise ConfigError(f"unknown controller '{choice}'; expected geo, indi or both")


def make_params(
    kind: ControllerKind,
    config: VehicleConfig,
    *,
    rate_hz: float,
    cf_scale: float,
    gains: Gains | None,
    filter: FilterParams | None,
    injected_noise: bool,
    model: ControlModel | None = None,
) -> ControllerParams:
    """The controller parameters of a replay: the defaults the flight used, then overrides.

    ``model`` replaces the controllers' model (e.g. an identified vehicle's, used as is).
    """
    params = default_params(kind, config, rate_hz=rate_hz, cf_scale=cf_scale)
    changes: dict[str, object] = {"apply_injected_noise": injected_noise}
    if model is not None:
        changes["model"] = model
    if gains is not None:
        changes["gains"] = gains
    if filter is not None:
        changes["filter"] = filter
    return params.with_overrides(**changes)


def run_controller(
    ticks: TickInputs, params: ControllerParams, reference: Reference | None
) -> ControllerReplay:
    """Evaluate one controller over the ticks (vectorised ``evaluate_log``)."""
    model = ModelArrays.from_model(params.model)
    output = evaluate_log(ticks.inputs, params, model, reference)
    source: ReferenceSource = "logged" if reference is not None else "model"
    return ControllerReplay(params.kind, params, model, output, source)


def replay(
    flightlog: FlightLog,
    controller: ControllerChoice | str = "both",
    *,
    config: VehicleConfig | None = None,
    cf_scale: float | None = None,
    gains: Gains | None = None,
    filter: FilterParams | None = None,
    rate_hz: float | None = None,
    injected_noise: bool = True,
    use_logged_reference: bool = True,
    model: ControlModel | None = None,
) -> ReplayResult:
    """Run ``controller`` ("geo", "indi" or "both") open-loop on ``flightlog``'s inputs.

    ``cf_scale`` defaults to the run's (metadata, else condition); ``rate_hz`` other than the
    logged rate resamples the ticks and regenerates the reference from the setpoints;
    ``injected_noise=False`` recomputes the commands without the logged feedback noise;
    ``model`` replaces both controllers' model (``cf_scale`` then does not apply).
    """
    kinds = _kinds(controller)
    if rate_hz is not None and not rate_hz > 0:
        raise ConfigError(f"controller rate must be positive, got {rate_hz} Hz")
    if cf_scale is not None and not cf_scale > 0:
        raise ConfigError(f"cf_scale must be positive, got {cf_scale}")
    config = config if config is not None else load_vehicle_config()
    scale = cf_scale if cf_scale is not None else resolve_cf_scale(flightlog)
    samples = LogSamples.from_flightlog(flightlog)
    t, on_logged = tick_times(samples, rate_hz)
    rate = rate_hz if rate_hz is not None else (samples.logged_rate_hz() or 500.0)
    ticks = inputs_at(samples, t)
    reference = logged_reference(samples, t) if (use_logged_reference and on_logged) else None
    replays = tuple(
        run_controller(
            ticks,
            make_params(
                kind,
                config,
                rate_hz=rate,
                cf_scale=scale,
                gains=gains,
                filter=filter,
                injected_noise=injected_noise,
                model=model,
            ),
            reference,
        )
        for kind in kinds
    )
    return ReplayResult(
        run=flightlog.run,
        label=samples.label,
        flown=flown_controller(flightlog),
        t=t,
        ticks_logged=on_logged,
        ticks=ticks,
        reference=reference,
        logged_w_cmd=logged_commands(samples, t, W_CMD_COLUMNS),
        logged_u=logged_commands(samples, t, U_COLUMNS),
        controllers=replays,
    )
