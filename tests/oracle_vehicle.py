"""The twin before its calibration to the study (docs/simulator.md#shipped-calibration).

``tests/golden/sim_oracle_vehicle.toml`` is the vehicle with the spec's assumed gains, reference
model and filter and the assumed plant: the timing oracle was recorded with it, and the tests
whose numbers are those of the assumed values (controller equations, the closed-loop smoke test,
config variants, the identification study) fly it, whatever the shipped calibration is.
"""

from pathlib import Path

ORACLE_VEHICLE = Path(__file__).resolve().parent / "golden" / "sim_oracle_vehicle.toml"
