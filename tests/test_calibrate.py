"""The calibration tool (issue 11): targets parsing, the [control] table, an oracle recovery,
common random numbers, the written config flying, and the in-memory metrics equal to ingest's.

Flights are tiny: exp2 GEO, one run, duration scale 0.05, physics at 500 Hz (every sensor and
controller rate of exp2 divides it).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from oracle_vehicle import ORACLE_VEHICLE

from fahex_analysis.cli.calibrate import (
    LOSSES,
    METHODS,
    MetricsEvaluator,
    calibrate_twin,
    known_statistics,
    read_targets,
)
from fahex_analysis.cli.sim import main as sim_main
from fahex_analysis.errors import ConfigError
from fahex_analysis.sim import calibrate as cal
from fahex_analysis.sim.targets import Cell
from fahex_analysis.vehicle import default_config_path, load_vehicle_config, read_config_toml

ROOT = Path(__file__).resolve().parents[1]
SCALE = 0.05
# The uncalibrated twin (its k_p = 16, c_f factor 0.8917 mean) as the base: ORACLE_VEHICLE.
TRUTH = {"k_p": 25.0, "cf_scale": 0.95}
CELLS = (("dz", "mean"), ("dx", "mean"))  # GEO's hover sag ∝ (1 − c_f)/k_p; load offset ∝ 1/k_p
BASE_EXTRA = """
[sim]
physics_rate_hz = 500.0

[calibration.unknowns.k_p]
bounds = [4.0, 64.0]
[calibration.unknowns.cf_scale]
bounds = [0.7, 1.1]
"""


def _cell(metric: str = "dx", statistic: str = "mean", **kw: object) -> str:
    fields = {"experiment": "exp2", "controller": "geo", "condition": "nominal",
              "metric": metric, "statistic": statistic, "value": 0.1, **kw}  # fmt: skip
    return "{ " + ", ".join(f"{k} = {cal.toml_value(v)}" for k, v in fields.items()) + " }"


def _targets(tmp_path: Path, *cells: str, name: str = "t.toml") -> Path:
    path = tmp_path / name
    path.write_text("cells = [\n" + "".join(f"  {c},\n" for c in cells) + "]\n")
    return path


# --- targets ------------------------------------------------------------------------------------


def test_the_shipped_targets_are_tables_1_and_3() -> None:
    t = read_targets(ROOT / "data" / "calibration" / "study_tables_1_3.toml")
    assert len(t.cells) == 40 + 24
    # Finding 1 (every case flown stably) as limits on the cases nearest to instability.
    assert len(t.limits) == 12 and all(c.limit for c in t.limits)
    assert {c.case for c in t.limits} == {
        (e, c, cond) for e, cond in (("exp4", "62.5hz"), ("exp4", "50hz"), ("exp5", "noise31"))
        for c in ("geo", "indi")
    }  # fmt: skip
    assert {c.case for c in t.cells} == {
        ("exp1", "geo", "nominal"), ("exp1", "indi", "nominal"), ("exp1", "geo", "cf0.5"),
        ("exp1", "indi", "cf0.5"), ("exp2", "geo", "nominal"), ("exp2", "indi", "nominal"),
    }  # fmt: skip
    by_key = {c.key: c.value for c in t.cells}
    assert by_key[("exp1", "geo", "cf0.5", "dz", "mean")] == 0.39
    assert by_key[("exp1", "indi", "nominal", "rise_roll", "mean")] == 0.24
    assert by_key[("exp2", "indi", "nominal", "e_pitch", "peak")] == 1.80
    assert by_key[("exp2", "geo", "nominal", "e_yaw", "mean")] == 0.22


@pytest.mark.parametrize(
    ("cell", "needle"),
    [
        (_cell("dtheta"), "unknown metric 'dtheta'; known metrics: dx, dy, dz, e_roll"),
        (_cell("dx", "median"), "statistic 'median' does not exist for metric 'dx'"),
        (_cell("rise_roll", "peak"), "known for it: mean, run_mean, run_std, not_reached"),
        (_cell(value=0.0), "value must be finite and > 0"),
        (_cell(condition="cf0.5"), "condition 'cf0.5' is not one of exp2's (nominal)"),
        (_cell(controller="pid"), "controller 'pid' is not one of geo, indi"),
        ("{ experiment = 'exp2', metric = 'dx' }", "missing controller, condition, statistic"),
        (_cell(weight=2), "unknown keys weight"),
    ],
)
def test_a_bad_cell_is_one_line_naming_file_and_cell(
    tmp_path: Path, cell: str, needle: str
) -> None:
    path = _targets(tmp_path, _cell("dz"), cell)
    with pytest.raises(ConfigError) as err:
        read_targets(path)
    text = str(err.value)
    assert text.startswith(f"{path}: cell 2 (") and needle in text and "\n" not in text


def test_targets_file_problems(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="repeats cell 1"):
        read_targets(_targets(tmp_path, _cell(), _cell()))
    (tmp_path / "empty.toml").write_text("description = 'x'\n")
    with pytest.raises(ConfigError, match="no target cells"):
        read_targets(tmp_path / "empty.toml")
    (tmp_path / "top.toml").write_text("cell = []\n")
    with pytest.raises(ConfigError, match="unknown top-level keys cell"):
        read_targets(tmp_path / "top.toml")


def test_limits_are_one_sided_bounds(tmp_path: Path) -> None:
    """A limit ("flew stably": peak tilt error at most 15°) costs nothing while it holds and
    grows as ln(twin / bound) above it; its case is flown like a cell's."""
    limit = _cell("e_lon", "peak", experiment="exp4", condition="50hz").replace("value", "at_most")
    path = _targets(tmp_path, _cell("dz"))
    path.write_text(path.read_text() + f"limits = [\n  {limit},\n]\n")
    t = read_targets(path)
    (bound,) = t.limits
    assert bound.limit and bound.value == 0.1 and not t.cells[0].limit
    assert t.cases == (("exp2", "geo", "nominal"), ("exp4", "geo", "50hz"))
    assert cal._residual(bound, 0.05) == 0.0 and cal._residual(bound, 0.1) == 0.0
    assert cal._residual(bound, 0.2) == pytest.approx(0.6931, abs=1e-4)
    assert cal._residual(t.cells[0], 0.05) == pytest.approx(-0.6931, abs=1e-4)
    path.write_text(path.read_text().replace("at_most", "value"))
    with pytest.raises(ConfigError, match=r"limit 1 \(exp4/geo/50hz/e_lon/peak\): .*at_most"):
        read_targets(path)
    both = _cell("dz").replace("value", "at_most")
    path.write_text(f"cells = [\n  {_cell('dz')},\n]\nlimits = [\n  {both},\n]\n")
    with pytest.raises(ConfigError, match="both a cell and a limit"):
        read_targets(path)


def test_damping_ratios_set_the_damping_gains_from_the_stiffness() -> None:
    """zeta_pos writes k_v = 2 ζ √k_p with the k_p of the same point (or of the config)."""
    raw = {"control": {"k_p": 16.0, "k_v": 8.0, "k_q": 144.0, "k_w": 24.0}}
    by_name = {u.name: u for u in cal.load_declaration(None)}
    zeta_pos, k_p = by_name["zeta_pos"], by_name["k_p"]
    assert cal.current_value(raw, zeta_pos) == 1.0  # 8 / (2 √16)
    assert cal.current_value(raw, by_name["zeta_att"]) == 1.0
    assert cal.changes_for(raw, [zeta_pos, k_p], [0.5, 25.0]) == {
        ("control", "k_v"): 5.0, ("control", "k_p"): 25.0,
    }  # fmt: skip
    assert cal.changes_for(raw, [zeta_pos], [2.0]) == {("control", "k_v"): 16.0}
    assert zeta_pos.parameter.where() == "control.k_v = 2ζ√k_p"
    with pytest.raises(ConfigError, match=r"both set control\.k_v"):
        cal.select_unknowns([*cal.load_declaration(None), cal.Unknown(
            "k_v", cal.PARAMETERS["k_v"], 2.0, 32.0)], None)  # fmt: skip


def test_soft_l1_loss_is_squared_near_the_fit_and_linear_far_from_it() -> None:
    import numpy as np

    small, large = np.array([0.01, -0.02]), np.array([3.0])
    assert cal.loss_of(small, "soft_l1") == pytest.approx(cal.loss_of(small, "squared"), rel=1e-3)
    c = cal.SOFT_L1_SCALE  # 2c|r| − 2c² far out: a 20× miss costs ≈ 3, not 9
    assert cal.loss_of(large, "soft_l1") == pytest.approx(2 * c * 3.0 - 2 * c * c, rel=0.05)
    assert cal.loss_of(large, "squared") == 9.0
    # The optimizer's residuals: cells softened, limits squared and weighted.
    r = np.array([3.0, 0.5])  # one cell, one limit
    w = cal.weighted(r, 1, "soft_l1")
    assert w[0] ** 2 == pytest.approx(cal.loss_of(r[:1], "soft_l1"))
    assert w[1] == cal.LIMIT_WEIGHT * 0.5


def test_known_statistics_are_what_metrics_csv_holds() -> None:
    known = known_statistics()
    assert known["e_lon"] == ("mean", "peak", "pooled_mean", "pooled_std", "run_mean", "run_std")
    assert "pooled_mean" not in known["dx"]
    assert METHODS == cal.METHODS and LOSSES == cal.LOSSES


# --- declaration and the config's [control] table ---------------------------------------------


def test_control_table_is_read_and_checked(tmp_path: Path) -> None:
    from fahex_analysis.control import default_params

    text = ORACLE_VEHICLE.read_text()  # no [control] table of its own
    good = tmp_path / "good.toml"
    good.write_text(text + "\n[control]\nk_p = 25.0\nw_q = 10\n")
    params = default_params("indi", load_vehicle_config(good))
    assert params.gains.k_p == 25.0 and params.gains.k_q == 144.0 and params.reference.w_q == 10
    bad = tmp_path / "bad.toml"
    bad.write_text(text + "\n[control]\nkp = 25.0\nk_v = -1\n")
    with pytest.raises(ConfigError, match=r"unknown \[control\] keys: kp \(known: k_p, k_v"):
        load_vehicle_config(bad)


def test_shipped_declaration_and_subsets() -> None:
    shipped = cal.load_declaration(None, cal.default_declaration_path())
    assert {"k_p", "zeta_pos", "k_q", "zeta_att", "w_c", "w_q", "cf_scale", "ctau_scale",
            "com_offset_z", "inertia_scale", "motor_time_constant", "esc_delay_ms",
            "vicon_latency_ms", "vibration_accel"} <= {u.name for u in shipped}  # fmt: skip
    # The shipped vehicle is calibrated: its own declaration is the set it was fitted with.
    declared = cal.load_declaration(None)
    names = [u.name for u in declared]
    assert "w_c" in names and "esc_delay_ms" not in names
    by_name = {u.name: u for u in shipped}
    assert all((u.low, u.high) == (by_name[u.name].low, by_name[u.name].high) for u in declared)
    raw = read_config_toml(default_config_path(), "x")
    for u in shipped:  # the shipped twin lies inside every bound
        assert u.low <= cal.current_value(raw, u) <= u.high, u.name
    assert [u.name for u in cal.select_unknowns(declared, ["k_q", "k_p"])] == ["k_q", "k_p"]
    with pytest.raises(ConfigError, match="'kq' is not declared; declared: k_p"):
        cal.select_unknowns(declared, ["kq"])
    per_rotor = cal.Unknown("cf_scale_3", cal.PARAMETERS["cf_scale_3"], 0.5, 1.5)
    with pytest.raises(ConfigError, match=r"cf_scale and cf_scale_3 both set plant\.cf_scale"):
        cal.select_unknowns([*declared, per_rotor], ["cf_scale", "cf_scale_3"])


def test_delays_are_whole_milliseconds() -> None:
    u = cal.Unknown("esc_delay_ms", cal.PARAMETERS["esc_delay_ms"], 0, 10)
    assert u.from_unit(0.26) == 3.0 and u.to_unit(2) == pytest.approx(0.2)


def test_cli_checks_arguments_before_flying(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    targets = _targets(tmp_path, _cell())
    out = tmp_path / "c.toml"
    assert sim_main(["calibrate", "--targets", str(targets), "--out", str(out),
                     "--unknowns", "k_p,nope"]) == 2  # fmt: skip
    assert "--unknowns: 'nope' is not declared" in capsys.readouterr().err
    assert sim_main(["calibrate", "--targets", str(tmp_path / "none.toml"), "--out", str(out)]) == 2
    assert "--targets" in capsys.readouterr().err and not out.exists()


# --- flights ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A base config (the twin at 500 Hz), the truth (k_p = 25, c_f × 0.95/0.8917) and targets
    flown by the truth, plus the truth's flight."""
    from fahex_analysis.sim.params import load_sim_params
    from fahex_analysis.sim.runner import simulate_batch
    from fahex_analysis.sim.scenario import make_spec

    folder = tmp_path_factory.mktemp("calibrate")
    text = ORACLE_VEHICLE.read_text() + BASE_EXTRA
    base = folder / "base.toml"
    base.write_text(text)
    raw = read_config_toml(base, "x")
    unknowns = cal.select_unknowns(cal.load_declaration(base), list(TRUTH))
    truth = folder / "truth.toml"
    truth.write_text(cal.render_config(text, cal.changes_for(raw, unknowns, list(TRUTH.values()))))
    spec = make_spec("exp2", "geo", "nominal", 1, duration_scale=SCALE)
    flown = simulate_batch([spec], load_vehicle_config(truth), load_sim_params(truth))[0]
    cells = [Cell("exp2", "geo", "nominal", m, s, 1.0) for m, s in CELLS]
    values = MetricsEvaluator().cell_values([MetricsEvaluator().run_summary(flown)], cells)
    targets = _targets(folder, *(_cell(k[3], k[4], value=v) for k, v in values.items()))
    return {"base": base, "truth": truth, "targets": targets, "flown": flown, "folder": folder}


def test_oracle_recovers_known_values(setup: dict[str, object]) -> None:
    """Targets flown with k_p = 25 and c_f common factor 0.95; start from 16 and 0.8917."""
    seen: list[cal.Evaluation] = []
    result = calibrate_twin(
        setup["targets"], config_path=setup["base"], runs=1,  # type: ignore[arg-type]
        duration_scale=SCALE, max_evals=7, on_evaluation=seen.append,
    )  # fmt: skip
    k_p, cf = result.values
    # Stated tolerance: k_p within 3 %, the c_f factor within 1 % (7 evaluations; converged
    # further it reaches 25.000 and 0.95000).
    assert k_p == pytest.approx(TRUTH["k_p"], rel=0.03)
    assert cf == pytest.approx(TRUTH["cf_scale"], rel=0.01)
    assert result.start_objective > 1.0 and result.objective < 1e-3 * result.start_objective
    assert [e.index for e in seen] == list(range(1, 8))
    assert seen[-1].best == result.objective or result.objective == min(e.objective for e in seen)
    out = Path(setup["folder"]) / "calibrated.toml"  # type: ignore[arg-type]
    out.write_text(result.toml)
    setup["calibrated"] = out
    setup["result"] = result


def test_objective_is_identical_at_the_same_point(setup: dict[str, object]) -> None:
    """Common random numbers: two fresh evaluations of the start point agree bit for bit."""
    first = setup.get("result")
    if first is None:
        pytest.skip("needs the oracle test's calibration")
    again = calibrate_twin(
        setup["targets"], config_path=setup["base"], runs=1,  # type: ignore[arg-type]
        duration_scale=SCALE, max_evals=1,
    )  # fmt: skip
    assert again.start_objective == first.start_objective  # type: ignore[attr-defined]
    assert again.evaluations[0].twin == first.evaluations[0].twin  # type: ignore[attr-defined]


def test_the_written_config_loads_and_flies_the_reported_fit(setup: dict[str, object]) -> None:
    from fahex_analysis.control import default_params

    path = setup.get("calibrated")
    if path is None:
        pytest.skip("needs the oracle test's calibration")
    assert isinstance(path, Path)
    result = setup["result"]
    assert isinstance(result, cal.CalibrationResult)
    config = load_vehicle_config(path)
    assert default_params("geo", config).gains.k_p == result.values[0]
    doc = tomllib.loads(path.read_text())
    block = doc["calibration"]
    assert block["targets_sha256"] == read_targets(setup["targets"]).sha256  # type: ignore[arg-type]
    assert block["runs_per_case"] == 1 and block["seeds"] == result.seeds
    assert block["unknowns"]["k_p"]["bounds"] == [4.0, 64.0]
    assert block["unknowns"]["cf_scale"]["value"] == result.values[1]
    # The input's comments survive; the calibrated file re-declares the fitted unknowns.
    assert "(paper)" in path.read_text()
    assert [u.name for u in cal.load_declaration(path)] == ["k_p", "cf_scale"]
    # Flying the written file gives the twin values the block reports.
    flown = cal._fly(path, list(cal.plan_specs(read_targets(setup["targets"]), runs=1,  # type: ignore[arg-type]
                     base_seed=0, duration_scale=SCALE)), MetricsEvaluator())  # fmt: skip
    cells = read_targets(setup["targets"]).cells  # type: ignore[arg-type]
    values = MetricsEvaluator().cell_values([s for _, s, _ in flown], cells)
    for row in block["cells"]:
        key = (row["experiment"], row["controller"], row["condition"], row["metric"],
               row["statistic"])  # fmt: skip
        assert values[key] == pytest.approx(row["twin"], rel=1e-5)


def test_in_memory_metrics_equal_those_of_the_ingested_log(setup: dict[str, object]) -> None:
    """What the calibration computes from the flown tables is what ingest → metrics gives."""
    from fahex_analysis.ingest.load import load_flightlog
    from fahex_analysis.metrics import run_metrics
    from fahex_analysis.sim.campaign import write_result

    flown = setup["flown"]
    folder = Path(setup["folder"])  # type: ignore[arg-type]
    path = folder / "exp2_geo_nominal_run01.mcap"
    write_result(flown, path, write_tlog=False)  # type: ignore[arg-type]
    ingested = run_metrics(load_flightlog(path, cache_dir=folder / "cache"))
    memory = MetricsEvaluator().run_summary(flown)  # type: ignore[arg-type]
    assert memory is not None
    for name in ("dx", "dy", "dz", "e_roll", "e_pitch", "e_yaw", "e_lon", "e_pos"):
        assert memory.stats(name) == ingested.stats(name), name  # type: ignore[attr-defined]
    assert memory.window == ingested.window  # type: ignore[attr-defined]
