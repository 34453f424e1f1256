"""Start-up stays fast: the commands import heavy modules only on the code paths that use them.

Each check runs in a fresh interpreter (``sys.modules`` of this test process is full already) and
asserts on what got imported, never on time (``benchmarks/bench_startup.py`` measures that).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

COMMANDS = ("sim", "ingest", "replay", "report", "identify", "calibrate", "refly")
# Seconds to import each on a quiet machine; none is needed to parse arguments or print --help.
HEAVY = (
    "scipy.signal",
    "scipy.stats",
    "scipy.optimize",
    "matplotlib",
    "numba",
    "jinja2",
    "rosbags",
    "pymavlink",
    "pyulog",
    "pandas",
    "numpy",  # ~0.25 s: the identifiers, the table declarations and the parsers need none of it
)

_PROBE = """
import contextlib, io, json, sys
import fahex_analysis.cli.{cmd} as cli
cli.build_parser()
with contextlib.redirect_stdout(io.StringIO()):
    try:
        cli.main(["--help"])
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in {roots!r} or m in {heavy!r})))
"""


def _imported_by(code: str) -> set[str]:
    """Modules (of HEAVY, and below them) loaded by running ``code`` in a fresh interpreter."""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return set(json.loads(done.stdout.strip().splitlines()[-1]))


def _heavy_in(modules: set[str], heavy: tuple[str, ...] = HEAVY) -> list[str]:
    return sorted(h for h in heavy if h in modules)


@pytest.mark.parametrize("cmd", COMMANDS)
def test_parser_and_help_import_nothing_heavy(cmd: str) -> None:
    roots = sorted({h.split(".")[0] for h in HEAVY})
    code = _PROBE.format(cmd=cmd, roots=roots, heavy=list(HEAVY))
    assert _heavy_in(_imported_by(code)) == [], f"fahex-{cmd} --help imports heavy modules"


def test_probe_sees_a_heavy_import() -> None:
    # The check itself can fail: a module that imports pandas at the top is reported.
    code = (
        "import json, sys\nimport fahex_analysis.ingest.mavlink_reader\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    assert "pandas" in _heavy_in(_imported_by(code))


def test_mcap_ingest_imports_no_signal_processing_plotting_or_bag_readers(tmp_path: Path) -> None:
    """The MCAP → Parquet path of fahex-ingest leaves pandas, scipy, numba, matplotlib, jinja2,
    the MAVLink/ULog readers and rosbags' bag reader stack unimported."""
    from fahex_analysis.flightlog import RunId
    from fahex_analysis.logformat.mcap_writer import write_run_mcap
    from fahex_analysis.logformat.samples import random_run_tables

    log = tmp_path / "exp1_geo_nominal_run01.mcap"
    tables = random_run_tables(np.random.default_rng(0), 2.0)
    write_run_mcap(
        log, tables, run=RunId("exp1", "geo", "nominal", 1), metadata={}, start_ns=10**18
    )
    out = tmp_path / "out"
    code = (
        "import contextlib, io, json, sys\n"
        "from fahex_analysis.cli.ingest import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    rc = main([{str(log)!r}, '--no-cache', '--out', {str(out)!r}])\n"
        "assert rc == 0, rc\n"
        "print(json.dumps(sorted(sys.modules)))"
    )
    modules = _imported_by(code)
    assert (out / log.stem / "pose.parquet").is_file()
    not_needed = (
        "pandas",  # tables are numpy Columns from reader to Parquet (fahex_analysis/columns.py)
        "scipy",  # the MCAP path rotates with fahex_analysis.quaternion (test_ingest_speed.py)
        "numba",
        "matplotlib",
        "jinja2",
        "pymavlink",
        "pyulog",
        "rosbags.highlevel",
    )
    assert _heavy_in(modules, not_needed) == []


@pytest.mark.parametrize("n", [2, 3, 200, 1000, 4001])
def test_clock_correlation_is_scipy_signal_correlate(n: int) -> None:
    # clock avoids importing scipy.signal with the same FFT steps: the numbers must be identical.
    from scipy import signal

    from fahex_analysis.ingest.clock import _correlate_full

    rng = np.random.default_rng(n)
    a, b = rng.standard_normal(n), rng.standard_normal(n)
    expected = signal.correlate(a, b, mode="full", method="fft")
    assert np.array_equal(_correlate_full(a, b), expected)
