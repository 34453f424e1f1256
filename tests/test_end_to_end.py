"""The backbone: simulate → write MCAP → ingest → metrics → report, compared with what the
simulator knows (its own tables and arrays), and the CLI's reproducibility check."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from fahex_analysis.cli.report import main as report_main
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.metrics import run_metrics
from fahex_analysis.sim.campaign import simulate_one, write_result
from fahex_analysis.sim.records import SimResult
from fahex_analysis.sim.scenario import make_spec

CASES = [
    ("exp1", "geo", "cf0.5"),
    ("exp2", "indi", "nominal"),
    ("exp3", "geo", "gust"),
    ("exp4", "indi", "50hz"),
    ("exp5", "indi", "noise31"),
]


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> list[tuple[SimResult, Path]]:
    folder = tmp_path_factory.mktemp("logs")
    out = []
    for exp, ctrl, cond in CASES:
        result = simulate_one(make_spec(exp, ctrl, cond, 1, duration_scale=0.15))
        path = folder / f"{result.spec.run.stem}.mcap"
        write_result(result, path, write_tlog=False)
        out.append((result, path))
    return out


ROTATED = {"state": ["vx", "vy", "vz"], "sim_state": ["vx", "vy", "vz"]}


def test_ingest_reproduces_every_simulated_table(
    flown: list[tuple[SimResult, Path]], tmp_path: Path
) -> None:
    for result, path in flown:
        log = load_flightlog(path, cache_dir=tmp_path)
        assert log.run == result.spec.run
        for name, expected in result.tables.items():
            got = log.table(name).reset_index(drop=True)
            assert len(got) == len(expected), (path.name, name)
            np.testing.assert_array_equal(got["t"].to_numpy(), expected["t"].to_numpy())
            for col in expected.columns:
                if col == "t":
                    continue
                e, g = expected[col].to_numpy(), got[col].to_numpy()
                if col in ROTATED.get(name, []):
                    # Odometry carries body-frame twist: world→body→world costs ~1e-16.
                    np.testing.assert_allclose(g, e, rtol=0, atol=1e-12, err_msg=f"{name}.{col}")
                elif e.dtype.kind in "fiub":
                    np.testing.assert_array_equal(g.astype(e.dtype), e, err_msg=f"{name}.{col}")
                else:
                    assert [str(x) for x in g] == [str(x) for x in e], f"{name}.{col}"


def test_ingest_with_a_renamed_topic_map(
    flown: list[tuple[SimResult, Path]], tmp_path: Path
) -> None:
    """A lab that renamed its topics: a TOML topic map makes the same tables come out."""
    from fahex_analysis.ingest.topics import load_topic_map
    from fahex_analysis.logformat.mcap_writer import write_run_mcap

    toml = tmp_path / "topics.toml"
    toml.write_text(
        '[topics]\npose = "/mocap/hex/pose"\nimu = "/kakute/imu"\nesc = "/kakute/esc"\n'
        'state = "/ekf/odom"\ncontroller = "/ctrl/state"\n'
    )
    topics = load_topic_map(toml)
    result, _ = flown[1]
    path = tmp_path / f"{result.spec.run.stem}.mcap"
    write_run_mcap(
        path, result.tables, run=result.spec.run, metadata=result.metadata,
        start_ns=result.start_ns, topic_map=topics,
    )  # fmt: skip
    log = load_flightlog(path, topic_map=topics, cache_dir=tmp_path)
    assert log.provenance.message_counts.get("/kakute/imu") == len(result.tables["imu"])
    for name in ("pose", "imu", "esc", "controller"):
        pd.testing.assert_frame_equal(
            log.table(name).reset_index(drop=True), result.tables[name], check_dtype=False
        )


def _direct_errors(tables: dict[str, pd.DataFrame]) -> tuple[float, float, int, float, float]:
    """‖e_p‖ mean, peak, sample count and e_lon mean, peak at Vicon samples within
    [experiment_start, experiment_end], computed directly from the simulator's arrays with numpy
    and scipy (no pandas joins, no project code): e_p = p_ref − p, attitude error q_ref ⊗ q⁻¹ as
    intrinsic ZYX angles, e_lon = √(e_φ² + e_θ²)."""
    ctrl, pose, events = tables["controller"], tables["pose"], tables["events"]
    t0 = float(events.t[events.name == "experiment_start"].iloc[0])
    t1 = float(events.t[events.name == "experiment_end"].iloc[0])
    tp = pose.t.to_numpy()
    keep = (tp >= t0) & (tp <= t1)
    idx = np.searchsorted(ctrl.t.to_numpy(), tp[keep], side="right") - 1
    p_ref = ctrl[["p_ref_x", "p_ref_y", "p_ref_z"]].to_numpy()[idx]
    p = pose[["x", "y", "z"]].to_numpy()[keep]
    norm = np.sqrt(((p_ref - p) ** 2).sum(axis=1))
    q_ref = ctrl[["q_ref_x", "q_ref_y", "q_ref_z", "q_ref_w"]].to_numpy()[idx]  # scalar last
    q = pose[["qx", "qy", "qz", "qw"]].to_numpy()[keep]
    err = Rotation.from_quat(q_ref) * Rotation.from_quat(q).inv()
    yaw_pitch_roll = np.degrees(err.as_euler("ZYX"))
    e_lon = np.hypot(yaw_pitch_roll[:, 2], yaw_pitch_roll[:, 1])
    return (
        float(norm.mean()),
        float(norm.max()),
        int(keep.sum()),
        float(e_lon.mean()),
        float(e_lon.max()),
    )


def test_pipeline_metrics_equal_a_direct_computation(
    flown: list[tuple[SimResult, Path]], tmp_path: Path
) -> None:
    for result, path in flown:
        metrics = run_metrics(load_flightlog(path, cache_dir=tmp_path))
        mean, peak, n, lon_mean, lon_peak = _direct_errors(result.tables)
        assert metrics.n_samples == n
        assert metrics.e_pos.mean == pytest.approx(mean, rel=1e-12)
        assert metrics.e_pos.peak == pytest.approx(peak, rel=1e-12)
        assert metrics.e_lon.mean == pytest.approx(lon_mean, rel=1e-9)
        assert metrics.e_lon.peak == pytest.approx(lon_peak, rel=1e-9)
        # And against the ground truth: the same computation on the true pose (/sim/state)
        # instead of Vicon. Vicon's 0.2 mm noise and 4 ms latency keep the two within a few mm.
        truth_tables = {**result.tables, "pose": result.tables["sim_state"]}
        true_mean, _, _, true_lon, _ = _direct_errors(truth_tables)
        assert abs(metrics.e_pos.mean - true_mean) < 2e-3, result.spec.run.stem
        assert abs(metrics.e_lon.mean - true_lon) < 0.1, result.spec.run.stem


def test_report_cli_writes_the_report_and_checks_it(
    flown: list[tuple[SimResult, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = [str(p) for _, p in flown]
    out = tmp_path / "report"
    expected = tmp_path / "expected.json"
    cache = ["--cache-dir", str(tmp_path / "cache"), "--quiet", "--no-pdf"]
    assert report_main([*logs, "--out", str(out), "--write-expected", str(expected), *cache]) == 0
    for name in ("metrics.csv", "metrics.json", "report.tex", "index.html"):
        assert (out / name).is_file()
    csv = pd.read_csv(out / "metrics.csv")
    assert list(csv.columns[:9]) == [
        "experiment", "controller", "condition", "metric", "statistic", "value", "unit",
        "n_runs", "n_samples",
    ]  # fmt: skip
    assert set(csv.experiment) == {"exp1", "exp2", "exp3", "exp4", "exp5"}
    assert (out / "tables" / "table1.tex").is_file()
    # Unchanged logs: the check passes.
    assert report_main([*logs, "--no-report", "--check", str(expected), *cache]) == 0
    # One number perturbed: the check fails and names it.
    doc = json.loads(expected.read_text())
    records = doc["metrics"]
    target = next(r for r in records if r["metric"] == "e_pos" and r["statistic"] == "mean")
    target["value"] *= 1.01
    expected.write_text(json.dumps(doc))
    capsys.readouterr()
    assert report_main([*logs, "--no-report", "--check", str(expected), *cache]) == 1
    printed = capsys.readouterr()
    assert "e_pos" in printed.out and target["experiment"] in printed.out


def test_check_refuses_other_logs_unless_matched_by_name(
    flown: list[tuple[SimResult, Path]], tmp_path: Path
) -> None:
    logs = [str(p) for _, p in flown[:2]]
    expected = tmp_path / "expected.json"
    cache = ["--cache-dir", str(tmp_path / "cache"), "--quiet", "--no-report"]
    assert report_main([*logs, "--write-expected", str(expected), *cache]) == 0
    doc = json.loads(expected.read_text())
    # As if recorded on another CPU: same runs, other bytes.
    doc["logs"]["sha256"] = {name: "0" * 64 for name in doc["logs"]["sha256"]}
    expected.write_text(json.dumps(doc))
    assert report_main([*logs, "--check", str(expected), *cache]) == 2
    assert report_main([*logs, "--check", str(expected), "--match-logs-by", "name", *cache]) == 0


def test_report_skips_a_broken_log_and_reports_the_rest(
    flown: list[tuple[SimResult, Path]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = flown[1][1]
    bad = tmp_path / "exp2_geo_nominal_run07.mcap"
    bad.write_bytes(good.read_bytes()[:300])  # the recorder died at once: nothing to recover
    out = tmp_path / "report"
    args = [str(good), str(bad), "--cache-dir", str(tmp_path / "c"), "--quiet", "--no-pdf"]
    capsys.readouterr()
    assert report_main([*args, "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "skipped" in err and "exp2_geo_nominal_run07.mcap" in err
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["provenance"]["skipped_runs"][0]["files"] == [str(bad)]
    assert report_main([*args, "--no-report", "--strict"]) == 2


def test_report_cli_one_line_error_for_a_non_log(tmp_path: Path) -> None:
    bad = tmp_path / "exp1_geo_nominal_run01.mcap"
    bad.write_text("not a log at all\n")
    assert report_main([str(bad), "--out", str(tmp_path / "r"), "--quiet"]) == 2
