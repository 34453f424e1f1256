"""Synthetic run tables at the spec's rates, for format tests and benchmarks (not physics).

Values are random (seeded) but shaped like real data: unit quaternions, rotor speeds in a
plausible range, a constant controller name, a few events. The simulator produces physically
meaningful tables; these only exercise the containers and codecs.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from fahex_analysis.flightlog import CONTROLLER_COLUMNS, TABLE_COLUMNS
from fahex_analysis.schema import table_frame

RATES_HZ = {"pose": 250.0, "imu": 500.0, "esc": 500.0, "state": 500.0, "controller": 500.0}


def _times(duration_s: float, rate_hz: float) -> np.ndarray:
    return np.arange(round(duration_s * rate_hz)) / rate_hz


def _unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q


def random_run_tables(
    rng: np.random.Generator, duration_s: float, *, controller: str = "indi", sim: bool = True
) -> dict[str, pd.DataFrame]:
    """Tables (``t`` in s from 0) for ``duration_s``: 250 Hz pose, 500 Hz imu/esc/state/ctrl."""
    tables: dict[str, pd.DataFrame] = {}
    t = _times(duration_s, RATES_HZ["pose"])
    q = _unit_quaternions(rng, len(t))
    tables["pose"] = table_frame(
        "pose",
        {
            "t": t,
            "x": rng.normal(size=len(t)),
            "y": rng.normal(size=len(t)),
            "z": rng.uniform(0, 2, len(t)),
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        },
    )
    t = _times(duration_s, RATES_HZ["imu"])
    imu = {"t": t}
    imu.update({c: rng.normal(size=len(t)) for c in TABLE_COLUMNS["imu"][1:]})
    tables["imu"] = table_frame("imu", imu)

    t = _times(duration_s, RATES_HZ["esc"])
    n = len(t)
    tables["esc"] = table_frame(
        "esc",
        {
            "t": np.repeat(t, 6),
            "rotor": np.tile(np.arange(1, 7, dtype=np.int64), n),
            "speed": rng.uniform(300.0, 900.0, 6 * n),
            "voltage": rng.uniform(22.0, 25.2, 6 * n),
            "current": rng.uniform(0.5, 20.0, 6 * n),
            "temperature": rng.uniform(25.0, 60.0, 6 * n),
        },
    )
    for name in ("state", "sim_state") if sim else ("state",):
        t = _times(duration_s, RATES_HZ["state"])
        q = _unit_quaternions(rng, len(t))
        state = {"t": t}
        state.update({c: rng.normal(size=len(t)) for c in ("x", "y", "z", "vx", "vy", "vz")})
        state.update({"qw": q[:, 0], "qx": q[:, 1], "qy": q[:, 2], "qz": q[:, 3]})
        state.update({c: rng.normal(size=len(t)) for c in ("wx", "wy", "wz")})
        tables[name] = table_frame(name, state)
    if sim:
        t = _times(duration_s, RATES_HZ["state"])
        wrench = {"t": t}
        wrench.update({c: rng.normal(size=len(t)) for c in TABLE_COLUMNS["sim_wrench"][1:]})
        tables["sim_wrench"] = table_frame("sim_wrench", wrench)

    t_sp = np.array([0.0, duration_s / 3, 2 * duration_s / 3])
    q = _unit_quaternions(rng, len(t_sp))
    tables["setpoint"] = table_frame(
        "setpoint",
        {
            "t": t_sp,
            "x": [0.0, 1.0, 1.0],
            "y": [0.0, 0.0, 1.0],
            "z": [1.0, 1.0, 1.5],
            "qw": q[:, 0],
            "qx": q[:, 1],
            "qy": q[:, 2],
            "qz": q[:, 3],
        },
    )
    t = _times(duration_s, RATES_HZ["controller"])
    ctrl: dict[str, object] = {
        "t": t,
        "controller": [controller] * len(t),
        "rate_hz": np.full(len(t), RATES_HZ["controller"]),
    }
    for c in CONTROLLER_COLUMNS[3:]:
        ctrl[c] = rng.normal(size=len(t))
    ctrl["saturated"] = rng.random(len(t)) < 0.1
    tables["controller"] = table_frame("controller", ctrl)
    tables["events"] = table_frame(
        "events",
        {
            "t": [0.0, duration_s / 3, duration_s / 2, duration_s - 0.002],
            "name": ["experiment_start", "step", "gust_on", "experiment_end"],
            "detail": ["", "x +1 m", "3.0 m/s from 90°", ""],
        },
    )
    return tables
