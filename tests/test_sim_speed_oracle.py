"""Short seeded runs fly exactly as recorded: samples of the truth, IMU, estimate, Vicon, ESC and
the controller's command at fixed stamps, from ``tests/golden/sim_speed_oracle.json``.

The other simulator tests compare the compiled paths with reference re-implementations, which
share their timing assumptions: a command applied one physics step early, or a Vicon sample
corrected one IMU sample late, passes them. These numbers were recorded from the per-step loop
(before the loop was compiled whole) and pin the timing as flown. Regenerate only on purpose:

    python tests/test_sim_speed_oracle.py --record
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from oracle_vehicle import ORACLE_VEHICLE

from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import load_vehicle_config

GOLDEN = Path(__file__).resolve().parent / "golden" / "sim_speed_oracle.json"
# Recorded with ORACLE_VEHICLE: the oracle pins timing, not the shipped vehicle's values.
# (experiment, controller, condition, runs): the load, the gust, injected noise, a slow rate.
CASES = {
    "exp2_indi": ("exp2", "indi", "nominal", (1,)),
    "exp3_gust_geo": ("exp3", "geo", "gust", (1,)),
    "exp5_noise31_geo": ("exp5", "geo", "noise31", (1, 2)),
    "exp4_125hz_indi": ("exp4", "indi", "125hz", (1,)),
}
SCALE = 0.05
# Sampled rows, as fractions of each table's length; columns: all but t (and the ESC's id).
FRACTIONS = (0.13, 0.52, 0.97)
TABLES = {
    "sim_state": None,
    "imu": None,
    "state": None,
    "pose": None,
    "esc": ["speed"],
    "controller": [f"w_cmd_{r}" for r in range(1, 7)] + [f"u_{r}" for r in range(1, 7)],
}
RTOL = 1e-9


def _samples(case: str) -> dict[str, Any]:
    experiment, controller, condition, runs = CASES[case]
    specs = [make_spec(experiment, controller, condition, r, duration_scale=SCALE) for r in runs]
    results = simulate_batch(
        specs, load_vehicle_config(ORACLE_VEHICLE), load_sim_params(ORACLE_VEHICLE)
    )
    out: dict[str, Any] = {}
    for res in results:
        for name, cols in TABLES.items():
            frame = res.tables[name]
            if cols is None:
                cols = [c for c in frame.columns if c != "t"]
            rows = [round(f * (len(frame) - 1)) for f in FRACTIONS]
            out[f"run{res.spec.run.run}/{name}"] = {
                "t": [float(frame["t"].iloc[i]) for i in rows],
                "columns": cols,
                "values": frame[cols].to_numpy(dtype=float)[rows].tolist(),
            }
    return out


@pytest.mark.parametrize("case", sorted(CASES))
def test_short_run_flies_as_recorded(case: str) -> None:
    golden = json.loads(GOLDEN.read_text())[case]
    got = _samples(case)
    assert sorted(got) == sorted(golden)
    for key, want in golden.items():
        have = got[key]
        assert have["columns"] == want["columns"], key
        np.testing.assert_array_equal(have["t"], want["t"], err_msg=key)
        np.testing.assert_allclose(
            np.array(have["values"]), np.array(want["values"]), rtol=RTOL, atol=1e-12,
            err_msg=key,
        )  # fmt: skip


def test_flying_in_chunks_equals_one_call() -> None:
    # With a progress callback the compiled loop is called once per chunk of steps; its state
    # (held command, Vicon queue, controller start) must carry over between calls.
    spec = [make_spec("exp2", "indi", "nominal", 1, duration_scale=SCALE)]
    config, sim = load_vehicle_config(), load_sim_params()
    seen: list[float] = []
    whole = simulate_batch(spec, config, sim)[0]
    chunked = simulate_batch(spec, config, sim, progress=seen.append)[0]
    assert len(seen) > 10 and seen[-1] == 1.0 and seen == sorted(seen)
    for name, frame in whole.tables.items():
        assert frame.equals(chunked.tables[name]), name


if __name__ == "__main__" and "--record" in sys.argv:
    GOLDEN.write_text(json.dumps({c: _samples(c) for c in sorted(CASES)}, indent=1) + "\n")
    print(f"wrote {GOLDEN}")
