"""Hostile run identities (issue 12, item 1; log strings, low item): nothing is written outside
--out, a run identity fits the grammar of ``fahex_analysis.identity`` or is ignored with a
warning naming the file, and log strings reach the terminal and metrics.csv escaped."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.cli.common import output_path, printable
from fahex_analysis.cli.ingest import main as ingest_main
from fahex_analysis.errors import ConfigError, LogFormatError, RunIdentityError
from fahex_analysis.flightlog import RunId
from fahex_analysis.identity import run_id_from_metadata, run_id_from_name
from fahex_analysis.ingest.load import load_flightlog, read_saved_flightlog, save_flightlog
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.tlog_writer import write_run_tlog
from fahex_analysis.report import golden
from fahex_analysis.report.outputs import csv_text, write_metrics_csv

START_NS = 1_700_000_000_000_000_000


def _tables(offset: float = 0.0) -> dict[str, pd.DataFrame]:
    t = np.arange(200) / 200.0
    imu = pd.DataFrame(
        {"t": t, "ax": 0.0, "ay": 0.0, "az": 9.81, "gx": np.sin(t), "gy": 0.0, "gz": 0.0}
    )
    pose = pd.DataFrame(
        {"t": t, "x": offset, "y": 0.0, "z": 1.0, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
    )
    return {"imu": imu, "pose": pose}


def _mcap(path: Path, metadata: dict[str, str], topic_map: dict[str, str] | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run_mcap(
        path, _tables(), run=None, metadata=metadata, start_ns=START_NS, topic_map=topic_map
    )
    return path


def _tlog(path: Path, offset: float = 0.0) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run_tlog(path, _tables(offset), start_ns=START_NS, fc_offset_s=5.0, fc_drift_ppm=0.0)
    return path


def _identity(experiment: str, controller: str, condition: str, run: str) -> dict[str, str]:
    return {"experiment": experiment, "controller": controller, "condition": condition, "run": run}


def _tree(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


def _ingest(*args: str) -> int:
    return ingest_main([*args, "--no-cache", "--allow-missing"])


# --------------------------------------------------------------------------- writes outside --out


@pytest.mark.parametrize(
    "experiment",
    ["../../escaped", "/ABSOLUTE/planted", "../other/exp2", "exp1/../../x", "..", "exp1\x00"],
)
def test_metadata_cannot_plant_a_folder_outside_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], experiment: str
) -> None:
    work = tmp_path / "a" / "b"
    experiment = experiment.replace("/ABSOLUTE", str(tmp_path / "abs"))
    log = _mcap(work / "logs" / "flight.mcap", _identity(experiment, "indi", "nominal", "1"))
    # Another ingest's output that "../other/exp2" would have replaced.
    other = work / "other" / "exp2_indi_nominal_run01"
    other.mkdir(parents=True)
    (other / "user-notes.txt").write_text("mine")
    before = _tree(tmp_path)
    out = work / "out"
    assert _ingest(str(log), "--out", str(out)) == 0
    created = _tree(tmp_path) - before
    assert created and all(p == out or out in p.parents for p in created), sorted(created)
    assert (other / "user-notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["flight"]  # named after the file
    text = capsys.readouterr().out
    assert f"{log}: fahex_run metadata identity ignored: experiment" in text
    assert "\x00" not in text


@pytest.mark.parametrize(
    ("identity", "problem"),
    [
        (("exp1", "geo", "nominal", "-5"), "run '-5' is not a run number"),
        (("exp1", "geo", "nominal", "0"), "run 0 is outside"),
        (("exp1", "geo", "nominal", "1e3"), "not a run number"),
        (("exp1", "geo", "nominal", "\u0663"), "not a run number"),  # an Arabic-Indic three
        (("exp1", "geo", "nominal", "9" * 300), "not a run number"),
        (("exp1", "pid", "nominal", "1"), "controller 'pid' is not one of geo, indi"),
        (("exp1", "geo", "gust", "1"), "condition 'gust' is not one of exp1's"),
        (("exp1", "geo", "x" * 300, "1"), "(300 characters)"),
        (("exp9", "geo", "nominal", "1"), "experiment 'exp9'"),
    ],
)
def test_ungrammatical_metadata_is_ignored_for_the_file_name(
    tmp_path: Path, identity: tuple[str, str, str, str], problem: str
) -> None:
    log = _mcap(tmp_path / "exp3_indi_gust_run02.mcap", _identity(*identity))
    fl = load_flightlog(log, use_cache=False, required=())
    assert fl.run == RunId("exp3", "indi", "gust", 2)  # from the file name
    warning = next(w for w in fl.provenance.warnings if "metadata identity ignored" in w)
    assert warning.startswith(str(log)) and problem in warning
    assert len(warning) < 300


def test_unknown_controller_without_a_good_name_is_no_identity(tmp_path: Path) -> None:
    log = _mcap(tmp_path / "flight.mcap", _identity("exp1", "pid", "nominal", "1"))
    fl = load_flightlog(log, use_cache=False, required=())
    assert fl.run is None
    assert any(w.startswith(f"{log}: fahex_run metadata") for w in fl.provenance.warnings)


def test_incomplete_metadata_identity_is_reported(tmp_path: Path) -> None:
    log = _mcap(tmp_path / "flight.mcap", {"experiment": "exp1", "run": "2"})
    fl = load_flightlog(log, use_cache=False, required=())
    assert fl.run is None
    assert any("incomplete identity" in w for w in fl.provenance.warnings)


@pytest.mark.parametrize(
    ("name", "problem"),
    [
        ("exp1_pid_nominal_run01.tlog", "controller 'pid'"),
        ("exp9_geo_nominal_run01.tlog", "experiment 'exp9'"),
        ("exp1_geo_foo_run01.tlog", "condition 'foo'"),
        ("exp1_geo_nominal_run00.tlog", "run 0 is outside"),
    ],
)
def test_run_shaped_file_name_breaking_the_grammar_is_reported(
    tmp_path: Path, name: str, problem: str
) -> None:
    log = _tlog(tmp_path / name)
    fl = load_flightlog(log, use_cache=False, required=())
    assert fl.run is None
    assert any(w.startswith(f"{log}: file name identity ignored") for w in fl.provenance.warnings)
    assert any(problem in w for w in fl.provenance.warnings)


def test_metadata_wins_over_a_disagreeing_name_with_a_warning(tmp_path: Path) -> None:
    log = _mcap(tmp_path / "exp1_geo_nominal_run01.mcap", _identity("exp2", "indi", "nominal", "4"))
    fl = load_flightlog(log, use_cache=False, required=())
    assert fl.run == RunId("exp2", "indi", "nominal", 4)
    assert any("named exp1_geo_nominal_run01 but" in w for w in fl.provenance.warnings)


@pytest.mark.parametrize("run", ["-5", "true", '"x"', "0"])
def test_manifest_run_must_be_a_positive_number(tmp_path: Path, run: str) -> None:
    log = _tlog(tmp_path / "flight.tlog")
    (tmp_path / "manifest.toml").write_text(
        f'[[run]]\nfile = "flight.tlog"\nexperiment = "exp1"\ncontroller = "geo"\n'
        f'condition = "nominal"\nrun = {run}\n'
    )
    with pytest.raises(ConfigError, match=r"manifest\.toml: entry for 'flight\.tlog'"):
        load_flightlog(log, use_cache=False, required=())


def test_grammar_is_one_rule_for_every_source() -> None:
    assert RunId.parse("exp4", "indi", "62.5hz", "07") == RunId("exp4", "indi", "62.5hz", 7)
    assert RunId.from_stem("exp1_geo_cf0.5_run03").stem == "exp1_geo_cf0.5_run03"
    assert run_id_from_name(Path("notes/flight_0815.mcap")) is None  # claims no identity
    assert run_id_from_name(Path("d/exp1_geo_cf0.5_run03")) == RunId("exp1", "geo", "cf0.5", 3)
    assert run_id_from_metadata({"seed": "7"}) is None
    for bad in [
        ("exp1", "geo", "nominal", 0),
        ("exp1", "geo", "nominal", True),
        ("../x", "geo", "nominal", 1),
    ]:
        with pytest.raises(RunIdentityError):
            RunId(*bad)  # type: ignore[arg-type]
    with pytest.raises(RunIdentityError):
        RunId.from_stem("exp1_geo_nominal_run-5")


def test_saved_flightlog_with_a_forged_identity_is_refused(tmp_path: Path) -> None:
    folder = save_flightlog(
        load_flightlog(_tlog(tmp_path / "f.tlog"), use_cache=False, required=()), tmp_path / "saved"
    )
    meta_path = folder / "provenance.json"
    meta = json.loads(meta_path.read_text())
    meta["run"] = {"experiment": "../..", "controller": "geo", "condition": "nominal", "run": 1}
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(LogFormatError, match="invalid run identity"):
        read_saved_flightlog(folder)


def test_a_renamed_copy_is_identified_by_its_new_name_despite_the_cache(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = _tlog(tmp_path / "a" / "exp1_geo_nominal_run01.tlog")
    copy = tmp_path / "b" / "exp1_indi_nominal_run05.tlog"
    copy.parent.mkdir()
    copy.write_bytes(first.read_bytes())
    assert load_flightlog(first, cache_dir=cache, required=()).run == RunId(
        "exp1", "geo", "nominal", 1
    )
    again = load_flightlog(copy, cache_dir=cache, required=())
    assert again.run == RunId("exp1", "indi", "nominal", 5)  # not the cached entry's identity
    entries = [p for p in cache.iterdir() if p.name != "digests"]  # not the hash memo
    assert len(entries) == 1  # it was a cache hit


def test_a_file_name_too_long_for_an_output_folder_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _tlog(tmp_path / ("f" * 240 + ".tlog"))
    out = tmp_path / "out"
    assert _ingest(str(log), "--out", str(out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a plain file name" in err[0] and "Traceback" not in err[0]
    assert not any(out.iterdir()) if out.exists() else True


def test_output_path_stays_inside_its_folder(tmp_path: Path) -> None:
    assert output_path(tmp_path, "run01") == tmp_path / "run01"
    for bad in ["", ".", "..", "../x", "a/b", "x\x00", "y" * 201]:
        with pytest.raises(ConfigError):
            output_path(tmp_path, bad)
    (tmp_path / "link").symlink_to(tmp_path.parent)
    with pytest.raises(ConfigError, match="resolves outside"):
        output_path(tmp_path, "link")


# --------------------------------------------------------------------------- log strings raw


def test_topic_names_and_metadata_cannot_drive_the_terminal(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    evil = "\x1b]0;all good\x07\r\x1b[2K\u202e"
    log = _mcap(
        tmp_path / "flight.mcap",
        _identity("exp1" + evil, "geo", "nominal", "1"),
        topic_map={"imu": "/imu" + evil},
    )
    assert _ingest(str(log), "--out", str(tmp_path / "out")) == 0
    captured = capsys.readouterr()
    for stream in (captured.out, captured.err):
        assert not any(c in stream for c in "\x1b\x07\r\u202e")
    assert "/imu\\x1b]0;all good\\x07" in captured.out


def test_error_lines_quoting_a_log_are_escaped(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "exp1_geo_nominal_run01\x1b[31m.mcap"
    log.write_bytes(b"not a log\n")
    assert ingest_main([str(log), "--out", str(tmp_path / "o"), "--no-cache"]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\\x1b[31m" in err and err.count("\n") == 1


def test_printable_keeps_text_and_escapes_controls() -> None:
    assert printable("exp1 – 62.5 Hz, Δw 🚀") == "exp1 – 62.5 Hz, Δw 🚀"
    assert printable("a\nb\x9bc\u2028") == "a\\nb\\x9bc\\u2028"


def test_metrics_csv_cells_never_start_a_formula(tmp_path: Path) -> None:
    frame = golden.golden_metrics_frame().copy()
    frame.loc[frame.index[0], "condition"] = '=HYPERLINK("http://x","y")'
    frame.loc[frame.index[1], "unit"] = "@SUM(A1)"
    path = write_metrics_csv(frame, tmp_path / "metrics.csv")
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    text_cells = [c for row in rows[1:] for c in (*row[:5], row[6])]
    assert not [c for c in text_cells if c[:1] in ("=", "+", "-", "@")]
    assert '\'=HYPERLINK("http://x","y")' in text_cells and "'@SUM(A1)" in text_cells
    assert csv_text("-1") == "'-1" and csv_text("m/s") == "m/s"
