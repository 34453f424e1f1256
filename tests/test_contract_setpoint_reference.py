"""Issue 10 item 2: the tracking metrics need pose and a reference — the setpoint or the
controller's reference model (docs/metrics.md#reference).

A log with only pose, setpoint and events (another recorder's) gets its tracking metrics against
the setpoint, and metrics.json records per run which reference was used; logs with the
controller table keep their numbers (``data/expected/samples.json``). Logs: the committed sample
run, rewritten by the project's MCAP writer with topics dropped.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.asof import asof_index
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.errors import MissingSignalError
from fahex_analysis.flightlog import FlightLog, RunId
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.metrics import ReferenceSource, error_signals, reference_source, run_metrics

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "data" / "samples"
SAMPLE = SAMPLES / "exp2_indi_nominal_run01.mcap"
KEEP = ("pose", "setpoint", "events")


@pytest.fixture(scope="module")
def sample() -> FlightLog:
    return load_flightlog(SAMPLE, use_cache=False)


def _only(log: FlightLog, names: tuple[str, ...]) -> FlightLog:
    return FlightLog({n: log.table(n) for n in names}, log.run, log.provenance)


def test_setpoint_is_the_reference_without_a_controller_table(sample: FlightLog) -> None:
    assert reference_source(sample) is ReferenceSource.CONTROLLER
    full = run_metrics(sample)
    assert full.reference is ReferenceSource.CONTROLLER
    bare = _only(sample, KEEP)
    assert reference_source(bare) is ReferenceSource.SETPOINT
    sig = error_signals(bare)  # was: MissingSignalError "controller"
    assert sig.reference is ReferenceSource.SETPOINT
    rm = run_metrics(bare, signals=sig)
    assert rm.reference is ReferenceSource.SETPOINT
    assert rm.window == full.window and rm.n_samples + rm.n_nan == full.n_samples + full.n_nan
    # e_p = setpoint − pose, the setpoint held as-of each pose sample (the pipeline's rule).
    pose, sp = sample.table("pose"), sample.table("setpoint")
    row = asof_index(sp["t"].to_numpy(), pose["t"].to_numpy())
    p_ref = sp[["x", "y", "z"]].to_numpy()[np.maximum(row, 0)]
    e_p = np.where((row >= 0)[:, None], p_ref - pose[["x", "y", "z"]].to_numpy(), np.nan)
    np.testing.assert_allclose(sig.ex, e_p[:, 0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(sig.e_pos, np.linalg.norm(e_p, axis=1), rtol=0, atol=1e-15)
    # A hover on one setpoint: the reference model starts at rest on it and stays, so here the
    # two references give the same numbers (a step is where they differ, below).
    assert rm.e_pos == full.e_pos and rm.e_roll == full.e_roll
    # Explicitly asked for, the setpoint reference is used even when the controller's exists.
    assert error_signals(sample, ReferenceSource.SETPOINT).reference == "setpoint"
    np.testing.assert_array_equal(error_signals(sample, ReferenceSource.SETPOINT).ex, sig.ex)


def test_after_a_step_the_setpoint_error_is_the_step_the_reference_error_the_lag() -> None:
    t = np.arange(0.0, 4.0, 0.004)  # 250 Hz pose, the vehicle stays at the origin
    pose = pd.DataFrame({"t": t, "x": 0.0, "y": 0.0, "z": 0.0, "qw": 1.0, "qx": 0.0})
    pose = pose.assign(qy=0.0, qz=0.0)
    setpoint = pd.DataFrame({"t": [0.0, 2.0], "x": [0.0, 1.0], "y": 0.0, "z": 0.0, "qw": 1.0})
    setpoint = setpoint.assign(qx=0.0, qy=0.0, qz=0.0)
    ramp = np.clip(t - 2.0, 0.0, None) / 2.0  # a reference that lags the step
    ctrl = pd.DataFrame({"t": t, "p_ref_x": ramp, "p_ref_y": 0.0, "p_ref_z": 0.0, "q_ref_w": 1.0})
    ctrl = ctrl.assign(q_ref_x=0.0, q_ref_y=0.0, q_ref_z=0.0)
    tables = {"pose": pose, "setpoint": setpoint}
    against_setpoint = error_signals(FlightLog(tables, None))
    against_reference = error_signals(FlightLog({**tables, "controller": ctrl}, None))
    after = t >= 2.0
    np.testing.assert_array_equal(against_setpoint.e_pos[after], 1.0)
    np.testing.assert_allclose(against_reference.e_pos[after], ramp[after])
    np.testing.assert_array_equal(against_setpoint.e_pos[~after], 0.0)


def test_neither_reference_is_a_clear_error(sample: FlightLog) -> None:
    with pytest.raises(MissingSignalError, match="controller or setpoint"):
        error_signals(_only(sample, ("pose", "events")))
    empty_ctrl = FlightLog(
        {**{n: sample.table(n) for n in KEEP}, "controller": sample.table("controller").iloc[:0]},
        sample.run,
    )
    assert reference_source(empty_ctrl) is ReferenceSource.SETPOINT


def test_report_of_a_pose_setpoint_events_log(sample: FlightLog, tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    origin_ns = int(sample.provenance.metadata["time_origin_ns"])
    run = RunId("exp2", "indi", "nominal", 2)
    tables = {n: sample.table(n) for n in KEEP}
    write_run_mcap(logs / f"{run.stem}.mcap", tables, run=run, metadata={}, start_ns=origin_ns)
    (logs / SAMPLE.name).symlink_to(SAMPLE)
    out = tmp_path / "report"
    args = [str(logs), "--out", str(out), "--no-cache", "--quiet", "--no-pdf", "--residuals"]
    assert report_main(args) == 0  # was 2: "no controller table: no tracking metrics"
    doc = json.loads((out / "metrics.json").read_text())
    references = {r["stem"]: r["reference"] for r in doc["runs"]}
    assert references == {run.stem: "setpoint", SAMPLE.stem: "controller"}
    skipped = {(r["run"], r["output"]) for r in doc["skipped_outputs"]}
    assert (run.stem, "residuals") in skipped  # the replay-based outputs it cannot give
    assert SAMPLE.stem in doc["replay"] and run.stem not in doc["replay"]
    pooled = [m for m in doc["metrics"] if m["metric"] == "e_pos" and m["statistic"] == "mean"]
    assert pooled and all(m["n_runs"] == 2 for m in pooled)


def test_numbers_of_logs_with_the_controller_table_do_not_change(tmp_path: Path) -> None:
    expected = ROOT / "data" / "expected" / "samples.json"
    args = [str(SAMPLES), "--no-report", "--no-cache", "--quiet", "--check", str(expected)]
    assert report_main(args) == 0
