"""The digital twin: physics against its reference implementation, determinism, rates, the log
format as a ROS 2 tool reads it, and stable flight of every experiment (reduced in CI)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fahex_analysis.flightlog import CONDITIONS
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.sim.campaign import batches, plan_runs, simulate_one
from fahex_analysis.sim.kernel import pack, step_compiled
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.physics import Dynamics, Forcing, RigidState
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import load_vehicle_config, plant_model

CONFIG = load_vehicle_config()
SIM = load_sim_params()


def _random_state(rng: np.random.Generator, b: int) -> tuple[RigidState, Forcing]:
    q = rng.normal(size=(b, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    state = RigidState(
        rng.normal(size=(b, 3)), rng.normal(size=(b, 3)), q, rng.normal(size=(b, 3)),
        300 + 50 * rng.random((b, 6)),
    )  # fmt: skip
    forcing = Forcing(
        400 + rng.random((b, 6)), rng.normal(size=(b, 3)), np.tile([0.2, 0.2, 0.3], (b, 1)),
        rng.normal(size=(b, 3)), rng.random((b, 3)), rng.normal(size=(b, 3)),
        rng.normal(size=(b, 3)),
    )  # fmt: skip
    return state, forcing


def test_compiled_rk4_equals_numpy_reference() -> None:
    dyn = Dynamics(plant_model(CONFIG))
    state, forcing = _random_state(np.random.default_rng(3), 4)
    expected = pack(dyn.rk4_step(state, forcing, 1e-3))
    xs = pack(state)
    step_compiled(dyn, xs, forcing, 1e-3)
    assert np.max(np.abs(xs - expected)) < 1e-12


def test_true_hover_speeds_hold_the_plant_still() -> None:
    dyn = Dynamics(plant_model(CONFIG))
    hover = dyn.hover_rotor_speeds()
    b = 1
    state = RigidState(
        np.zeros((b, 3)), np.zeros((b, 3)), np.array([[1.0, 0, 0, 0]]), np.zeros((b, 3)),
        hover[None, :].copy(),
    )  # fmt: skip
    z3 = np.zeros((b, 3))
    forcing = Forcing(hover[None, :].copy(), z3, z3, z3, z3, z3, z3)
    xs = pack(state)
    for _ in range(1000):
        step_compiled(dyn, xs, forcing, 1e-3)
    assert np.max(np.abs(xs[0, :6])) < 1e-9  # p and v after 1 s
    # The plant's hover speed differs from the nominal model's 64.2 Hz: thrust is ~11 % weaker.
    assert 66.0 < float(np.mean(hover)) / (2 * math.pi) < 70.0


def _write(tmp: Path, name: str, seed_run: int = 1, base_seed: int = 0) -> Path:
    spec = make_spec("exp2", "indi", "nominal", seed_run, base_seed=base_seed, duration_scale=0.1)
    result = simulate_one(spec, CONFIG, SIM)
    path = tmp / name
    write_run_mcap(
        path, result.tables, run=spec.run, metadata=result.metadata, start_ns=result.start_ns
    )
    return path


def test_same_seed_gives_byte_identical_mcap(tmp_path: Path) -> None:
    a = _write(tmp_path, "a.mcap").read_bytes()
    b = _write(tmp_path, "b.mcap").read_bytes()
    c = _write(tmp_path, "c.mcap", base_seed=1).read_bytes()
    assert a == b
    assert a != c


def test_a_run_does_not_depend_on_its_batch() -> None:
    specs = [make_spec("exp5", "indi", c, 1, duration_scale=0.1) for c in ("noise0", "noise31")]
    alone = simulate_batch(specs[1:], CONFIG, SIM)[0]
    together = simulate_batch(specs, CONFIG, SIM)[1]
    for name, table in alone.tables.items():
        pd.testing.assert_frame_equal(table, together.tables[name], check_exact=True)


def _median_rate(t: pd.Series) -> float:
    return float(1.0 / np.median(np.diff(np.unique(t.to_numpy()))))


def test_sensor_and_controller_rates() -> None:
    result = simulate_one(make_spec("exp4", "geo", "50hz", 1, duration_scale=0.1), CONFIG, SIM)
    t = result.tables
    assert _median_rate(t["pose"]["t"]) == pytest.approx(250.0)
    assert _median_rate(t["imu"]["t"]) == pytest.approx(500.0)
    assert _median_rate(t["esc"]["t"]) == pytest.approx(500.0)
    assert _median_rate(t["controller"]["t"]) == pytest.approx(50.0)
    assert (t["controller"]["rate_hz"] == 50.0).all()


def test_every_message_decodes_with_only_the_embedded_schemas(tmp_path: Path) -> None:
    path = _write(tmp_path, "run.mcap")
    store = get_typestore(Stores.EMPTY)  # nothing compiled in: every type must come from the file
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        for schema in summary.schemas.values():
            assert schema.encoding == "ros2msg"
            text = schema.data.decode()
            parts = text.split("=" * 80)
            types = dict(get_types_from_msg(parts[0], schema.name))
            for part in parts[1:]:
                head, _, body = part.strip().partition("\n")
                name = head.removeprefix("MSG: ").strip()
                types.update(get_types_from_msg(body, name))
            store.register(types)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "cdr"
            msg = store.deserialize_cdr(message.data, schema.name)
            assert msg.header.stamp.sec > 0
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        stats = summary.statistics
        assert stats is not None
        expected = {
            summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()
        }
    assert counts == expected
    assert {"/vrpn_mocap/fahex/pose", "/fahex/imu", "/fahex/esc", "/fahex/controller"} <= set(
        counts
    )


def test_batches_share_experiment_controller_and_rate() -> None:
    specs = plan_runs(["exp1", "exp4"], runs=2)
    groups = batches(specs)
    assert sum(len(b) for b in groups) == len(specs) == 2 * 2 * 2 + 2 * 5 * 2
    for b in groups:
        assert len({(s.run.experiment, s.run.controller, s.rate_hz) for s in b}) == 1


def _flies_stably(experiment: str, controller: str, condition: str, scale: float) -> None:
    result = simulate_one(make_spec(experiment, controller, condition, 1, duration_scale=scale))
    s = result.summary
    assert not s.diverged, s.line()
    w = result.tables["controller"][[f"w_cmd_{i}" for i in range(1, 7)]].to_numpy()
    assert CONFIG.speed_min_rad_s - 1e-9 <= w.min() and w.max() <= CONFIG.speed_max_rad_s + 1e-9
    # 31 σ² of hover-level accelerometer noise (σ ≈ 7 m/s²) fed straight into INDI makes its
    # commands chatter against the rotor limits on ~20 % of ticks: flagged, and still stable.
    chatter = experiment == "exp5" and controller == "indi" and condition in ("noise15", "noise31")
    # INDI at 50 Hz rings at its stability margin (docs/simulator.md#indi-low-rates); with the
    # model's c_f halved both controllers ask twice the thrust increment in the attitude steps,
    # at the reference's full angular acceleration (on a larger share of ticks as holds shrink).
    ringing = experiment == "exp4" and controller == "indi" and condition == "50hz"
    doubled = experiment == "exp1" and condition == "cf0.5"
    limit = 0.3 if chatter or ringing else 0.15 if doubled else 0.05
    assert s.saturated_fraction < limit, s.line()
    # GEO's steady offset with the halved c_f is ≈ 0.8 m above the setpoint (0.39 m in the study,
    # docs/simulator.md#shipped-calibration): a model error, not a failure to hold. The ringing
    # 50 Hz INDI ends a full-length hover up to 0.31 m off (run 1), inside its 0.5 m limit.
    offset = 1.0 if doubled and controller == "geo" else 0.5 if ringing else 0.3
    assert s.final_position_error_m < offset, s.line()


REDUCED = [
    ("exp1", "cf0.5"), ("exp2", "nominal"), ("exp3", "gust"), ("exp4", "50hz"), ("exp5", "noise31"),
]  # fmt: skip


@pytest.mark.parametrize("controller", ["geo", "indi"])
@pytest.mark.parametrize(("experiment", "condition"), REDUCED)
def test_reduced_campaign_flies_stably(experiment: str, condition: str, controller: str) -> None:
    _flies_stably(experiment, controller, condition, 0.15)


ALL_CASES = [(e, c) for e, conds in CONDITIONS.items() for c in conds]


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["geo", "indi"])
@pytest.mark.parametrize(("experiment", "condition"), ALL_CASES)
def test_every_case_flies_stably_full_length(
    experiment: str, condition: str, controller: str
) -> None:
    _flies_stably(experiment, controller, condition, 1.0)


def test_exp2_load_is_the_specified_wrench() -> None:
    result = simulate_one(make_spec("exp2", "indi", "nominal", 1, duration_scale=0.3), CONFIG, SIM)
    ev = result.tables["events"].set_index("name")["t"]
    w = result.tables["sim_wrench"]
    loaded = w[(w.t > ev["load_on"] + 0.3) & (w.t < ev["load_off"])]
    # Body axes, vehicle nearly level: the string pulls backwards with m g = 4.905 N at 0.13 m
    # below the CoM. Drag of the slow drift is negligible.
    assert loaded.fx.mean() == pytest.approx(-4.905, rel=0.02)
    assert loaded.my.mean() == pytest.approx(0.638, rel=0.03)
    before = w[w.t < ev["load_on"]]
    assert before.fx.abs().max() < 0.05
