"""Unit conversions shared by writers and readers, so a value logged and read back is bit-exact."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def rpm_to_rad_s(rpm: ArrayLike) -> NDArray[np.float64]:
    """Mechanical RPM (any float dtype) → rad/s as float64."""
    # Multiply then divide (not by a pre-divided constant): the readers use this exact formula,
    # so a speed the simulator derives from logged RPM is bit-identical to the ingested one.
    return np.asarray(rpm, dtype=np.float64) * (2.0 * math.pi) / 60.0


def rad_s_to_rpm(speed: ArrayLike) -> NDArray[np.float64]:
    """rad/s → RPM as float64 (the writers' formula; float32 for the EscTelemetry message)."""
    return np.asarray(speed, dtype=np.float64) * 60.0 / (2.0 * math.pi)
