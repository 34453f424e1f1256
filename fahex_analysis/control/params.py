"""Controller parameters: gains, reference model, INDI filter, rate, model. Data, not constants."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Literal

from fahex_analysis.errors import ConfigError
from fahex_analysis.vehicle import ControlModel, VehicleConfig, control_model

ControllerKind = Literal["geo", "indi"]
CONTROLLER_KINDS: tuple[ControllerKind, ...] = ("geo", "indi")


def _require_positive(obj: object) -> None:
    """ConfigError naming every field of the dataclass ``obj`` that is not finite and > 0."""
    bad = [
        f"{f.name} = {getattr(obj, f.name)!r}"
        for f in fields(obj)  # type: ignore[arg-type]
        if not (
            isinstance(getattr(obj, f.name), int | float)
            and not isinstance(getattr(obj, f.name), bool)
            and 0 < getattr(obj, f.name) < math.inf
        )
    ]
    if bad:
        raise ConfigError(f"{type(obj).__name__}: must be finite and positive: {'; '.join(bad)}")


@dataclass(frozen=True)
class Gains:
    """Error-controller gains, identical for both controllers (docs/control.md#gains)."""

    k_p: float = 16.0  # 1/s²
    k_v: float = 8.0  # 1/s
    k_q: float = 144.0  # 1/s²
    k_w: float = 24.0  # 1/s

    def __post_init__(self) -> None:
        _require_positive(self)


@dataclass(frozen=True)
class ReferenceParams:
    """Reference-model parameters (docs/control.md#reference-parameters)."""

    w_p: float = 2.0  # rad/s
    zeta_p: float = 1.0
    v_max: float = 1.0  # m/s
    # m/s². The spec assumes 3; a level fully actuated hexarotor has only ≈ 8–11 N of lateral
    # force (2.7–3.7 m/s²), so 3 m/s² waypoint accelerations saturate rotors for long stretches.
    a_max: float = 2.0
    w_q: float = 12.0  # rad/s
    zeta_q: float = 1.0
    rate_max: float = 3.0  # rad/s
    accel_max: float = 40.0  # rad/s²

    def __post_init__(self) -> None:
        _require_positive(self)


@dataclass(frozen=True)
class FilterParams:
    """INDI's second-order low-pass H(s) = ω_c² / (s² + 2ζ_c ω_c s + ω_c²)."""

    w_c: float = 100.0  # rad/s
    zeta_c: float = 1.0

    def __post_init__(self) -> None:
        _require_positive(self)


@dataclass(frozen=True)
class ControllerParams:
    """Everything a controller needs besides its inputs and state."""

    kind: ControllerKind
    model: ControlModel
    rate_hz: float = 500.0
    gains: Gains = field(default_factory=Gains)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    filter: FilterParams = field(default_factory=FilterParams)
    apply_injected_noise: bool = True  # replay can recompute the command without the noise

    def __post_init__(self) -> None:
        if self.kind not in CONTROLLER_KINDS:
            raise ConfigError(f"unknown controller '{self.kind}'; expected one of geo, indi")
        if not 0 < self.rate_hz < math.inf:
            raise ConfigError(f"controller rate must be positive and finite, got {self.rate_hz} Hz")

    @property
    def dt(self) -> float:
        """Controller sample time [s]."""
        return 1.0 / self.rate_hz

    def with_overrides(self, **changes: object) -> ControllerParams:
        """A copy with some fields replaced (counterfactual replay)."""
        return replace(self, **changes)  # type: ignore[arg-type]


# The vehicle TOML's optional [control] table sets these fields by name (one table: the
# controllers share gains, reference model and INDI's filter); the rest keep the defaults above.
CONTROL_KEYS: tuple[str, ...] = (
    *(f.name for f in fields(Gains)),
    *(f.name for f in fields(ReferenceParams)),
    *(f.name for f in fields(FilterParams)),
)


def default_params(
    kind: ControllerKind,
    config: VehicleConfig,
    *,
    rate_hz: float = 500.0,
    cf_scale: float = 1.0,
) -> ControllerParams:
    """Parameters of ``kind`` for a vehicle config (its ``[control]`` gains, reference model
    and INDI filter over the defaults), model c_f scaled by ``cf_scale``."""
    overrides = dict(config.control)

    def picked(cls: type) -> dict[str, float]:
        names = {f.name for f in fields(cls)}
        return {k: v for k, v in overrides.items() if k in names}

    return ControllerParams(
        kind=kind,
        model=control_model(config, cf_scale),
        rate_hz=rate_hz,
        gains=Gains(**picked(Gains)),
        reference=ReferenceParams(**picked(ReferenceParams)),
        filter=FilterParams(**picked(FilterParams)),
    )
