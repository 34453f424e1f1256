"""Re-flying a logged run in the twin (issue 13 item 3): the log's schedule rebuilt, the flight
reproduced, the other controller flown on it, and ``fahex-report --compare``.

Flights are tiny: exp2, one run, duration scale 0.2 (5.1 simulated s). The schedules of the other
experiments are checked through MCAPs holding only the twin's setpoint and events tables (what
``sim/refly.py`` reads), written by the project's own writer and read back by ingest.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli.refly import compare_logs, read_log, refly_log, schedule_of
from fahex_analysis.cli.report import main as report_main
from fahex_analysis.cli.sim import main as sim_main
from fahex_analysis.errors import LogFormatError
from fahex_analysis.ingest.load import load_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.metrics import SIGNAL_NAMES
from fahex_analysis.schema import table_frame
from fahex_analysis.sim.campaign import simulate_one, write_result
from fahex_analysis.sim.records import start_ns_of
from fahex_analysis.sim.refly import schedule_from_log
from fahex_analysis.sim.scenario import RunSpec, Scenario, build_scenario, make_spec

SCALE = 0.2
SETPOINT_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
TABLE3 = [
    (m, s) for m in ("dx", "dy", "dz", "e_roll", "e_pitch", "e_yaw") for s in ("mean", "peak")
]


@pytest.fixture(scope="module")
def flown(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A twin exp2 GEO log, as ``fahex-sim exp2 --runs 1 --duration-scale 0.2`` writes it."""
    spec = make_spec("exp2", "geo", "nominal", 1, duration_scale=SCALE)
    path = tmp_path_factory.mktemp("flown") / f"{spec.run.stem}.mcap"
    write_result(simulate_one(spec), path, write_tlog=False)
    return path


def _schedule_log(path: Path, spec: RunSpec, extra_events: list[tuple[float, str, str]]) -> Path:
    """An MCAP with the twin's setpoint and events tables of ``spec`` (no flight)."""
    sc = build_scenario(spec)
    sp = np.concatenate((sc.setpoint_p, sc.setpoint_q), axis=1)
    setpoint = table_frame(
        "setpoint",
        {"t": sc.setpoint_t, **{c: sp[:, j] for j, c in enumerate(SETPOINT_COLUMNS)}},
    )
    events = sorted([*sc.events, *extra_events], key=lambda e: e[0])
    tables = {
        "setpoint": setpoint,
        "events": table_frame(
            "events",
            {
                "t": np.array([e[0] for e in events]),
                "name": [e[1] for e in events],
                "detail": [e[2] for e in events],
            },
        ),
    }
    write_run_mcap(path, tables, run=spec.run, metadata={}, start_ns=start_ns_of(spec))
    return path


def _assert_same_scenario(got: Scenario, want: Scenario) -> None:
    assert got.duration_s == pytest.approx(want.duration_s, abs=1e-9)
    np.testing.assert_allclose(got.setpoint_t, want.setpoint_t, atol=1e-9)
    np.testing.assert_allclose(got.setpoint_p, want.setpoint_p, atol=1e-12)
    np.testing.assert_allclose(got.setpoint_q, want.setpoint_q, atol=1e-12)
    assert [(n, d) for _, n, d in got.events] == [(n, d) for _, n, d in want.events]
    np.testing.assert_allclose([t for t, _, _ in got.events], [t for t, _, _ in want.events])
    for name in ("load_on_s", "load_off_s"):
        a, b = getattr(got, name), getattr(want, name)
        assert (a is None) == (b is None), name
        if a is not None:
            assert a == pytest.approx(b, abs=1e-9), name


@pytest.mark.parametrize(
    ("experiment", "condition"),
    [("exp1", "cf0.5"), ("exp2", "nominal"), ("exp3", "gust"), ("exp4", "50hz"),
     ("exp5", "noise3")],
)  # fmt: skip
def test_schedule_rebuilt_from_a_log_is_the_twins_own(
    experiment: str, condition: str, tmp_path: Path
) -> None:
    spec = make_spec(experiment, "geo", condition, 2, duration_scale=SCALE)
    # exp3's logged gust events are the twin's output, not its input: they must be dropped.
    gusts = [(2.5, "gust_on", "fan jet"), (3.0, "gust_off", "fan jet")] if spec.gust else []
    log = _schedule_log(tmp_path / f"{spec.run.stem}.mcap", spec, gusts)
    flightlog = read_log(log, use_cache=False)
    schedule = schedule_of(flightlog, str(log))
    _assert_same_scenario(schedule.scenario, build_scenario(spec))
    assert schedule.t_offset_s == 0.0
    assert bool(schedule.notes) == spec.gust  # the replaced gust events are said


def test_schedule_of_a_flown_twin_log_is_the_twins_own(flown: Path) -> None:
    schedule = schedule_of(read_log(flown, use_cache=False), str(flown))
    want = build_scenario(make_spec("exp2", "geo", "nominal", 1, duration_scale=SCALE))
    _assert_same_scenario(schedule.scenario, want)


def test_a_later_log_clock_is_shifted_onto_the_twins() -> None:
    # A lab log: 30 s on the ground and climbing before the experiment; the twin starts
    # SETTLE_S (2 s) before experiment_start, at the setpoint active then.
    t = np.array([0.0, 10.0, 31.0])
    p = np.array([[0, 0, 0], [0, 0, 1.0], [0.5, 0, 1.0]])
    q = np.tile([2.0, 0, 0, 0], (3, 1))  # not unit: normalised
    events = [(5.0, "arm", ""), (30.0, "experiment_start", "x"), (40.0, "experiment_end", "x")]
    sched = schedule_from_log(t, p, q, events, experiment="exp4", source="lab.mcap")
    sc = sched.scenario
    assert sched.t_offset_s == 28.0
    np.testing.assert_allclose(sc.setpoint_t, [0.0, 3.0])
    np.testing.assert_allclose(sc.setpoint_p, [[0, 0, 1.0], [0.5, 0, 1.0]])
    np.testing.assert_allclose(sc.setpoint_q[:, 0], 1.0)
    assert [(e[0], e[1]) for e in sc.events] == [
        (2.0, "experiment_start"),
        (12.0, "experiment_end"),
    ]
    assert sc.duration_s == pytest.approx(12.5)


def test_refly_with_the_same_plant_controller_and_seed_reproduces_the_metrics(
    flown: Path, tmp_path: Path
) -> None:
    outcome = refly_log(flown, tmp_path / "refly", use_cache=False)
    (path,) = outcome.paths
    assert path.name == "exp2_geo_nominal_run01.refly-geo.mcap"
    reflown = read_log(path, use_cache=False)
    assert reflown.run is not None and reflown.run.stem == "exp2_geo_nominal_run01"
    assert reflown.provenance.metadata["refly_of"] == "exp2_geo_nominal_run01"
    comparison = compare_logs(flown, path, use_cache=False)
    # The logged seed gives the same random streams (noise, biases, vibration, initial offsets)
    # and the rebuilt schedule equals the twin's: the flight is the same to rounding.
    for metric, statistic in TABLE3:
        assert comparison.pair(metric, statistic).ratio == pytest.approx(1.0, abs=1e-9)


def test_refly_with_another_seed_stays_close(flown: Path, tmp_path: Path) -> None:
    outcome = refly_log(flown, tmp_path / "refly", seed=1, use_cache=False)
    comparison = compare_logs(flown, outcome.paths[0], use_cache=False)
    # Other noise streams and initial offsets: not the same flight. The metrics set by the
    # physics (GEO's load offset, sag and pitch) stay within 15 %; dy (≈ 1.5 mm), e_roll (the
    # calibrated plant's CoM is 0.5 mm off laterally) and e_yaw are noise-level here and are not
    # asserted.
    for metric in ("dx", "dz", "e_pitch"):
        for statistic in ("mean", "peak"):
            ratio = comparison.pair(metric, statistic).ratio
            assert 0.85 <= ratio <= 1.15, (metric, statistic, ratio)


def test_refly_with_the_other_controller(flown: Path, tmp_path: Path) -> None:
    out = tmp_path / "refly"
    assert sim_main(["refly", str(flown), "--out", str(out), "--controller", "indi",
                     "--no-cache"]) == 0  # fmt: skip
    path = out / "exp2_geo_nominal_run01.refly-indi.mcap"
    reflown = load_flightlog(path, use_cache=False)
    assert reflown.run is not None and reflown.run.controller == "indi"
    assert set(reflown.table("controller")["controller"]) == {"indi"}
    comparison = compare_logs(flown, path, use_cache=False)
    # INDI measures the model error away: no hover sag, a fraction of GEO's load offset.
    assert comparison.pair("dz", "mean").ratio < 0.5
    assert comparison.pair("dx", "mean").ratio < 0.5


def test_compare_writes_every_metric(flown: Path, tmp_path: Path) -> None:
    refly = refly_log(flown, tmp_path / "refly", use_cache=False).paths[0]
    out = tmp_path / "cmp"
    assert report_main(["--compare", str(flown), str(refly), "--out", str(out), "--no-cache"]) == 0
    with (out / "compare.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["metric", "statistic", "unit", "flown", "reflown", "diff", "ratio"]
    got = {(r["metric"], r["statistic"]) for r in rows}
    assert got == {(m, s) for m in SIGNAL_NAMES for s in ("mean", "peak")}
    frame = pd.read_csv(out / "compare.csv")
    np.testing.assert_allclose(frame["diff"], frame["reflown"] - frame["flown"], atol=1e-15)
    tex = (out / "compare.tex").read_text(encoding="utf-8")
    html = (out / "index.html").read_text(encoding="utf-8")
    assert tex.count(r"\\") == len(rows) + 1 and r"$|\Delta x|$ mean [m]" in tex
    assert html.count("<tr><th>") == len(rows) + 1 and "|Δz| peak [m]" in html  # + the head
    assert (out / ".fahex-report").exists()


@pytest.mark.parametrize("missing", ["setpoint", "events"])
def test_a_log_without_setpoints_or_events_is_refused_in_one_line(
    missing: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = make_spec("exp2", "geo", "nominal", 1, duration_scale=SCALE)
    log = _schedule_log(tmp_path / f"{spec.run.stem}.mcap", spec, [])
    saved = load_flightlog(log, use_cache=False, required=()).tables
    tables = {n: f for n, f in saved.items() if n != missing}
    write_run_mcap(log, tables, run=spec.run, metadata={}, start_ns=start_ns_of(spec))
    code = sim_main(["refly", str(log), "--out", str(tmp_path / "out"), "--no-cache"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"fahex-sim refly: {log}: ")
    assert ("setpoint" if missing == "setpoint" else "experiment_start") in err[0]
    assert not (tmp_path / "out").exists()


def test_an_exp2_log_without_load_events_is_refused() -> None:
    events = [(1.0, "experiment_start", "exp2"), (4.0, "experiment_end", "exp2")]
    with pytest.raises(LogFormatError, match="load_on"):
        schedule_from_log(
            [0.0], [[0, 0, 1.0]], [[1.0, 0, 0, 0]], events, experiment="exp2", source="x.mcap"
        )
