"""Layering (issue 10): the core imports no stage, and ``.ci/import_graph.py``'s check can fail.

The core is ``fahex_analysis`` minus the stages (``ingest replay metrics report``) and minus
``fahex_analysis.cli``, the entry points that wire the stages together and may import them.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / ".ci" / "import_graph.py"


@pytest.fixture(scope="module")
def ig() -> ModuleType:
    """``.ci/import_graph.py`` as a module (``.ci`` is not a package)."""
    spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def _tree(root: Path) -> None:
    """A minimal project: a clean core module, a stage, and a CLI module importing the stage."""
    _write(root, "fahex_analysis/__init__.py", "")
    _write(root, "fahex_analysis/clean.py", "import numpy\nfrom fahex_analysis import errors\n")
    _write(root, "fahex_analysis/errors.py", "")
    _write(root, "fahex_analysis/cli/__init__.py", "")
    _write(root, "fahex_analysis/cli/run.py", "from fahex_analysis.ingest.load import go\n")
    _write(root, "ingest/__init__.py", "")
    _write(root, "ingest/load.py", "from fahex_analysis.errors import X\ndef go(): pass\n")


def test_the_core_imports_no_stage(ig: ModuleType) -> None:
    bad = ig.core_violations(ig.import_graph(ROOT))
    assert bad == {}, f"core modules importing a stage: {bad}"
    graph = ig.import_graph(ROOT)
    # The graph is the project's: the stage folders are named as they install.
    assert "fahex_analysis.ingest.ros_reader" in graph
    assert "fahex_analysis.logformat.tables" in graph
    assert "fahex_analysis.frames" in graph["fahex_analysis.logformat.tables"]


def test_the_script_passes_on_the_project() -> None:
    done = subprocess.run(
        [sys.executable, str(SCRIPT)], capture_output=True, text=True, check=False
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "fahex_analysis.logformat.tables: none" in done.stdout


def test_cli_modules_may_import_stages(ig: ModuleType, tmp_path: Path) -> None:
    _tree(tmp_path)
    graph = ig.import_graph(tmp_path)
    assert graph["fahex_analysis.cli.run"] == {"fahex_analysis.ingest.load"}
    assert ig.core_violations(graph) == {}
    assert ig.report(tmp_path)[1] == 0


@pytest.mark.parametrize(
    ("rel", "text"),
    [
        ("fahex_analysis/bad.py", "from fahex_analysis.ingest.load import go\n"),
        ("fahex_analysis/bad.py", "import fahex_analysis.ingest.load as load\n"),
        ("fahex_analysis/bad.py", "from fahex_analysis import ingest\n"),
        # Lazy imports count: start-up speed is no licence to import upward.
        ("fahex_analysis/bad.py", "def f():\n    from fahex_analysis.ingest import load\n"),
        (
            "fahex_analysis/bad.py",
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
            "    from fahex_analysis.ingest.load import go\n",
        ),
        # Relative: fahex_analysis/sub/bad.py, two dots up is fahex_analysis.
        (
            "fahex_analysis/sub/bad.py",
            "class A:\n    def m(self):\n        from ..ingest import load\n",
        ),
    ],
)
def test_a_core_module_importing_a_stage_fails(
    ig: ModuleType, tmp_path: Path, rel: str, text: str
) -> None:
    _tree(tmp_path)
    _write(tmp_path, "fahex_analysis/sub/__init__.py", "")
    _write(tmp_path, rel, text)
    name = "fahex_analysis." + rel.removeprefix("fahex_analysis/").removesuffix(".py").replace(
        "/", "."
    )
    bad = ig.core_violations(ig.import_graph(tmp_path))
    assert list(bad) == [name]
    assert bad[name][0].startswith("fahex_analysis.ingest")
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--root", str(tmp_path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 1
    assert f"  {name}: fahex_analysis.ingest" in done.stdout
    assert "FAIL: 1 of" in done.stdout


@pytest.fixture(scope="module")
def small_mcap(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import numpy as np

    from fahex_analysis.flightlog import RunId
    from fahex_analysis.logformat.mcap_writer import write_run_mcap
    from fahex_analysis.logformat.samples import random_run_tables

    path = tmp_path_factory.mktemp("layering") / "exp1_geo_nominal_run01.mcap"
    tables = random_run_tables(np.random.default_rng(3), 1.0)
    write_run_mcap(
        path, tables, run=RunId("exp1", "geo", "nominal", 1), metadata={}, start_ns=10**18
    )
    return path


def _bug(*_: object, **__: object) -> None:
    raise TypeError("a bug of ours")


def test_a_bug_in_the_reader_is_an_internal_error_not_a_bad_file(
    small_mcap: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    from fahex_analysis.cli import ingest as ingest_cli
    from fahex_analysis.ingest import ros_reader

    # The old reader caught TypeError (and KeyError, IndexError, AssertionError …) as corrupt
    # data: this bug reached the user as "unreadable ROS log", exit 2.
    monkeypatch.setattr(ros_reader, "_select", _bug)
    argv = [str(small_mcap), "--out", str(tmp_path / "out"), "--no-cache"]
    assert ingest_cli.main(argv) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("fahex-ingest: internal error (TypeError: a bug of ours)")
    assert "please report" in err[0] and "--debug" in err[0]
    with pytest.raises(TypeError, match="a bug of ours"):
        ingest_cli.main([*argv, "--debug"])


def test_a_bug_in_the_mcap_walker_keeps_its_traceback(
    small_mcap: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fahex_analysis.flightlog import Provenance
    from fahex_analysis.ingest import mcap_walker
    from fahex_analysis.ingest.ros_reader import read_ros_columns
    from fahex_analysis.ingest.topics import TopicMap

    monkeypatch.setattr(mcap_walker.McapWalker, "_hand", _bug)
    with pytest.raises(TypeError, match="a bug of ours"):
        read_ros_columns(small_mcap, TopicMap(), Provenance(), required=())
    # Unindexed (no summary): the sequential scan used to swallow it as "bad record skipped".
    cut = small_mcap.parent / "cut.mcap"
    data = small_mcap.read_bytes()
    cut.write_bytes(data[: len(data) * 3 // 4])
    with pytest.raises(TypeError, match="a bug of ours"):
        read_ros_columns(cut, TopicMap(), Provenance(), required=())
