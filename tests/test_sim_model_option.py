"""``fahex-sim --model``: GEO flown with the vehicle's whole model loses its hover bias."""

from __future__ import annotations

import numpy as np
import pandas as pd

from fahex_analysis.replay.identify_model import full_model
from fahex_analysis.sim.params import load_sim_params
from fahex_analysis.sim.runner import simulate_batch
from fahex_analysis.sim.scenario import make_spec
from fahex_analysis.vehicle import ControlModel, load_vehicle_config


def _hover_bias(model: ControlModel | None) -> tuple[float, float]:
    """(mean tilt deg, mean altitude offset m) of a GEO hover after the settle."""
    config = load_vehicle_config()
    spec = make_spec("exp4", "geo", "500hz", 1, duration_scale=0.3)
    result = simulate_batch([spec], config, load_sim_params(), controller_model=model)[0]
    truth: pd.DataFrame = result.tables["sim_state"]
    late = truth[truth.t >= truth.t.iloc[-1] - 2.0]
    qx, qy = late.qx.to_numpy(), late.qy.to_numpy()
    tilt = np.degrees(np.arccos(np.clip(1 - 2 * (qx**2 + qy**2), -1, 1))).mean()
    z_sp = float(result.tables["setpoint"].z.iloc[-1])
    return float(tilt), float(late.z.mean() - z_sp)


def test_geo_with_the_true_model_has_no_hover_bias() -> None:
    # The shipped config's plant is the twin's truth: as the controllers' model it is exact.
    nominal_tilt, nominal_dz = _hover_bias(None)
    exact_tilt, exact_dz = _hover_bias(full_model(load_vehicle_config()))
    # The bias GEO has with the nominal model (shipped plant: ≈ 0.45° tilt, ≈ 0.24 m low).
    assert nominal_tilt > 0.3 and nominal_dz < -0.1
    assert exact_tilt < 0.2 * nominal_tilt
    assert abs(exact_dz) < 0.2 * abs(nominal_dz)
