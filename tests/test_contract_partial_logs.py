"""Issue 10: each stage asks only for what it uses.

Ingest writes every table a log gives and names the ones replay would need that it lacks (exit 0;
exit 2 only when no table at all was found). The report computes the tracking metrics of a log
without the odometry (``state``) or ESC topic and names the replay-based outputs it skipped, on
the console, in metrics.json and in index.html; ``--strict`` keeps the all-or-nothing behaviour.
Logs are the committed sample run rewritten by the project's MCAP writer with topics dropped.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from fahex_analysis.cli.ingest import main as ingest_main
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.flightlog import RunId
from fahex_analysis.ingest.load import load_flightlog, read_saved_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.report.pipeline import analyse_logs, build_report

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "samples" / "exp2_indi_nominal_run01.mcap"
REAL = ROOT.parent / "shared" / "reallogs"
TRUTH = {"sim_state", "sim_wrench"}  # a lab recorder has no simulator truth (and sim_state is
# an Odometry that the reader would otherwise take as the state by message type)


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The sample run as three logs: complete, without ``state``, without ``esc``."""
    folder = tmp_path_factory.mktemp("partial")
    log = load_flightlog(SAMPLE, use_cache=False)
    origin_ns = int(log.provenance.metadata["time_origin_ns"])
    out: dict[str, Path] = {"complete": SAMPLE}
    for drop, run in (("state", 2), ("esc", 3)):
        tables = {n: log.tables[n] for n in log.tables if n not in TRUTH | {drop}}
        path = folder / f"no_{drop}" / f"exp2_indi_nominal_run0{run}.mcap"
        path.parent.mkdir()
        identity = RunId("exp2", "indi", "nominal", run)
        write_run_mcap(path, tables, run=identity, metadata={}, start_ns=origin_ns)
        out[drop] = path
    return out


def test_ingest_writes_what_it_can_and_names_the_rest(
    partial: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    args = [str(partial["state"]), str(partial["esc"]), "--out", str(out), "--no-cache"]
    assert ingest_main(args) == 0  # was 2: "required signal 'state' not found"
    text = capsys.readouterr().out
    assert "missing: state (not in the log" in text and "missing: esc (not in the log" in text
    for run, lacking in (("exp2_indi_nominal_run02", "state"), ("exp2_indi_nominal_run03", "esc")):
        meta = json.loads((out / run / "provenance.json").read_text())
        assert meta["missing_tables"] == [lacking]
        assert lacking not in meta["tables"] and {"pose", "imu", "controller"} <= set(
            meta["tables"]
        )
        assert not (out / run / f"{lacking}.parquet").exists()
        assert f"no '{lacking}' signal in" in " ".join(meta["provenance"]["warnings"])
    # Old scripts keep working; --strict is the old default.
    assert (
        ingest_main([*args[:1], "--out", str(tmp_path / "o2"), "--no-cache", "--allow-missing"])
        == 0
    )
    capsys.readouterr()
    assert ingest_main([*args[:1], "--out", str(tmp_path / "o3"), "--no-cache", "--strict"]) == 2
    assert "required signal 'state' not found" in capsys.readouterr().err


def test_a_log_without_any_known_signal_is_written_as_provenance_naming_its_topics(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sample = load_flightlog(SAMPLE, use_cache=False)
    # Simulator truth on another topic: sim_wrench is never searched by message type.
    log = tmp_path / "exp2_indi_nominal_run01.mcap"
    write_run_mcap(
        log,
        {"sim_wrench": sample.tables["sim_wrench"]},
        run=sample.run,
        metadata={},
        start_ns=0,
        topic_map={"sim_wrench": "/force_torque"},
    )
    assert ingest_main([str(log), "--out", str(tmp_path / "o"), "--no-cache"]) == 0
    out = capsys.readouterr().out
    assert "warning: no table could be built" in out
    assert "/force_torque" in out and "--topic-map" in out
    saved = read_saved_flightlog(tmp_path / "o" / "exp2_indi_nominal_run01")
    assert len(saved.tables) == 0  # a log like any other: commands say what it lacks
    assert any("no table could be built" in w for w in saved.provenance.warnings)


def test_metrics_of_a_partial_log_equal_those_of_the_complete_log(
    partial: dict[str, Path],
) -> None:
    numbers = {}
    for key in ("complete", "state", "esc"):
        analyses, failures = analyse_logs([partial[key]], use_cache=False)
        assert not failures, failures
        frame = build_report(analyses, None).metrics_df
        numbers[key] = frame.drop(columns=["run"], errors="ignore")
    assert len(numbers["complete"]) > 20
    pd.testing.assert_frame_equal(numbers["state"], numbers["complete"])
    pd.testing.assert_frame_equal(numbers["esc"], numbers["complete"])


def test_report_names_the_outputs_it_skipped(
    partial: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    logs = [str(partial["state"]), str(partial["esc"])]
    args = [*logs, "--no-cache", "--quiet", "--no-pdf", "--residuals"]
    assert report_main([*args, "--out", str(out)]) == 0  # was 2: "all logs failed"
    err = capsys.readouterr().err
    assert "Traceback" not in err
    for run, lacking in (("exp2_indi_nominal_run02", "state"), ("exp2_indi_nominal_run03", "esc")):
        assert f"{run}: residuals not computed: no {lacking} table in the log" in err
    doc = json.loads((out / "metrics.json").read_text())
    skipped = {(s["run"], s["output"]) for s in doc["skipped_outputs"]}
    assert {
        ("exp2_indi_nominal_run02", "residuals"),
        ("exp2_indi_nominal_run03", "residuals"),
    } <= skipped
    # The one representative run of the case is drawn; its replay figures are named too.
    assert {o for _, o in skipped} == {
        "residuals",
        "figure replay_residual",
        "figure disturbance_exp2",
    }
    assert doc["metrics"] and not doc["replay"]
    assert (out / "figures" / "fig2_exp2.png").is_file()
    html = (out / "index.html").read_text()
    assert 'id="not-computed"' in html and "no esc table in the log" in html
    # --strict: the old all-or-nothing behaviour.
    assert report_main([*args, "--no-report", "--strict"]) == 2
    assert "required signal 'state' not found" in capsys.readouterr().err


REAL_NAMES = (
    "bintel-mocap-visionpose-2019-05-03.bag",
    "rl-ardrone2-imu-odom.bag",
    "dkla-copter33-pixhawk-log171.bin",
    "eaics-plane385-cube-bench.tlog",
    "pyulog-cubeorange-vtol-small.ulg",
    "SITL-pyulog-px4events-escstatus.ulg",
    "crab-loadcell-servo-ros2jazzy.mcap",  # a legged robot: readable, no signal ingest knows
)


def test_real_logs_ingest_without_flags_and_report_says_what_it_cannot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if not all((REAL / n).is_file() for n in REAL_NAMES):
        pytest.skip(f"{REAL} is absent")
    logs = [str(REAL / n) for n in REAL_NAMES]
    assert ingest_main([*logs, "--out", str(tmp_path / "o"), "--no-cache"]) == 0
    text = capsys.readouterr().out
    assert text.count("  missing: ") == len(REAL_NAMES)
    assert "warning: no table could be built" in text and "/load_cell_data" in text
    assert "missing: pose, esc, setpoint (not in the log" in text  # DataFlash, tlog, ULog
    assert "rc_out " in text  # the flight-controller outputs are kept, and read back:
    for name in REAL_NAMES:
        saved = load_flightlog(tmp_path / "o" / Path(name).stem, required=())
        assert len(saved.tables) >= (0 if name.startswith("crab") else 2)
    # Nothing of them is a tracking metric (no controller reference): each says why, one line.
    # The saved folders are the report's logs (no second ingest).
    assert report_main([str(tmp_path / "o"), "--no-report", "--quiet", "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("fahex-report: skipped: ")]
    assert len(lines) == len(REAL_NAMES)
    assert all(
        "no tracking metrics (they need pose and a reference: the controller's or the setpoint)"
        in x
        for x in lines
    )
    assert f"fahex-report: nothing to report: all {len(REAL_NAMES)} runs were skipped" in err


def test_a_report_of_nothing_analysable_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Every log skipped: exit 2, each log's reason, then one line: nothing to report."""
    bad = tmp_path / "exp2_geo_nominal_run01.mcap"
    bad.write_bytes(b"not a flight log")
    assert report_main([str(bad), "--out", str(tmp_path / "r"), "--quiet", "--no-cache"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == "fahex-report: nothing to report: the only run was skipped"
    assert any(line.startswith("fahex-report: skipped: ") for line in err[:-1])
    assert not (tmp_path / "r").exists()
