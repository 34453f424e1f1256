"""Reproducibility check: expected metrics written and checked, drifts, diff, other-log refusal."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from fahex_analysis.errors import CheckError
from fahex_analysis.report import golden
from fahex_analysis.report.expected import (
    DEFAULT_ATOL,
    DEFAULT_RTOL,
    Drift,
    check_expected,
    format_diff_table,
    write_expected,
)

HASHES = {f"exp1_geo_nominal_run{i:02d}.mcap": f"{i:064x}" for i in range(3)}


@pytest.fixture
def recorded(tmp_path: Path) -> tuple[pd.DataFrame, Path]:
    df = golden.golden_metrics_frame()
    path = write_expected(df, tmp_path / "expected.json", tool_version="0.1.0", log_hashes=HASHES)
    return df, path


def _where(df: pd.DataFrame, *key: str) -> pd.Series:
    cols = ["experiment", "controller", "condition", "metric", "statistic"]
    mask = pd.Series(True, index=df.index)
    for c, v in zip(cols, key, strict=True):
        mask &= df[c] == v
    assert int(mask.sum()) == 1
    return mask


def test_unchanged_metrics_pass(recorded: tuple[pd.DataFrame, Path]) -> None:
    df, path = recorded
    result = check_expected(df.sample(frac=1.0, random_state=3), path, log_hashes=HASHES)
    assert result.ok and result.drifts == ()
    assert result.n_compared == len(df) == 305
    assert (result.rtol, result.atol) == (DEFAULT_RTOL, DEFAULT_ATOL) == (1e-6, 1e-9)
    assert result.summary().startswith(f"305 numbers compared with {path}, all within")
    assert result.expected_tool_version == "0.1.0"


def test_one_perturbed_number_is_named_in_the_diff(recorded: tuple[pd.DataFrame, Path]) -> None:
    df, path = recorded
    bad = df.copy()
    mask = _where(bad, "exp4", "indi", "50hz", "e_lon", "pooled_mean")
    original = float(bad.loc[mask, "value"].iloc[0])
    bad.loc[mask, "value"] = original * 1.001
    result = check_expected(bad, path, log_hashes=HASHES)
    assert not result.ok
    (drift,) = result.drifts
    assert drift[:6] == ("exp4", "indi", "50hz", "e_lon", "pooled_mean", "value")
    assert drift.expected == original
    assert drift.relative_change == pytest.approx(1e-3)
    table = format_diff_table(result)
    lines = table.splitlines()
    assert lines[0].split() == [
        "experiment",
        "controller",
        "condition",
        "metric",
        "statistic",
        "kind",
        "expected",
        "got",
        "rel.",
        "change",
    ]
    assert lines[2].split()[:6] == ["exp4", "indi", "50hz", "e_lon", "pooled_mean", "value"]
    assert lines[2].endswith("+0.1 %")
    assert (
        lines[-1]
        == f"1 of 305 numbers differ from {path} beyond tolerance (rtol=1e-06, atol=1e-09)"
    )
    # columns are aligned: every row as wide as the header rule
    assert len({len(ln) for ln in lines[:2]}) == 1


def test_change_within_tolerance_passes(recorded: tuple[pd.DataFrame, Path]) -> None:
    df, path = recorded
    near = df.copy()
    near["value"] = near["value"] * (1 + 5e-7)
    assert check_expected(near, path, log_hashes=HASHES).ok
    assert not check_expected(near, path, log_hashes=HASHES, rtol=1e-7).ok


def test_missing_extra_nan_and_count_changes_are_drifts(
    recorded: tuple[pd.DataFrame, Path],
) -> None:
    df, path = recorded
    changed = df.copy()
    gone = _where(changed, "exp2", "geo", "nominal", "dz", "peak")
    changed = changed[~gone]
    extra = pd.DataFrame(
        [("exp2", "geo", "nominal", "e_lon", "pooled_mean", 0.3, "deg", 10, 100)],
        columns=df.columns,
    )
    changed = pd.concat([changed, extra], ignore_index=True)
    changed.loc[_where(changed, "exp1", "geo", "nominal", "dx", "mean"), "n_samples"] = 2499
    changed.loc[_where(changed, "exp3", "geo", "gust", "e_yaw", "mean"), "value"] = float("nan")
    result = check_expected(changed, path, log_hashes=HASHES)
    kinds = sorted((d.kind, d.metric) for d in result.drifts)
    assert kinds == [("extra", "e_lon"), ("missing", "dz"), ("n_samples", "dx"), ("value", "e_yaw")]
    nan_drift = next(d for d in result.drifts if d.kind == "value")
    assert nan_drift.got is None and nan_drift.relative_change is None
    assert result.n_compared == 306
    # a NaN recorded as NaN (golden exp5 indi noise15 pooled_std) compares equal
    assert all(d.condition != "noise15" for d in result.drifts)


def test_different_logs_are_refused_not_diffed(recorded: tuple[pd.DataFrame, Path]) -> None:
    df, path = recorded
    other = dict(HASHES)
    other["exp1_geo_nominal_run02.mcap"] = "f" * 64
    with pytest.raises(CheckError, match="refusing to compare metrics of different logs") as exc:
        check_expected(df, path, log_hashes=other)
    message = str(exc.value)
    assert "exp1_geo_nominal_run02.mcap" in message and str(path) in message
    fewer = dict(list(HASHES.items())[:2])
    with pytest.raises(CheckError, match="recorded from 3 logs, given 2"):
        check_expected(df, path, log_hashes=fewer)
    # the same content under other names (logs moved or renamed) is the same input
    renamed = {f"moved/{k}": v for k, v in HASHES.items()}
    assert check_expected(df, path, log_hashes=renamed).ok


def test_unreadable_expected_files_raise_check_error(tmp_path: Path) -> None:
    df = golden.golden_metrics_frame()
    with pytest.raises(CheckError, match="not found"):
        check_expected(df, tmp_path / "nope.json", log_hashes=HASHES)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CheckError, match=r"bad\.json: not an expected-metrics JSON file"):
        check_expected(df, tmp_path / "bad.json", log_hashes=HASHES)
    (tmp_path / "other.json").write_text(json.dumps({"schema": "fahex-metrics/1"}))
    with pytest.raises(CheckError, match="schema 'fahex-metrics/1'"):
        check_expected(df, tmp_path / "other.json", log_hashes=HASHES)


def test_expected_file_is_deterministic_and_exact(tmp_path: Path) -> None:
    df = golden.golden_metrics_frame()
    a = write_expected(df, tmp_path / "a.json", tool_version="0.1.0", log_hashes=HASHES)
    b = write_expected(df.iloc[::-1], tmp_path / "b.json", tool_version="0.1.0",
                       log_hashes=dict(reversed(list(HASHES.items()))))  # fmt: skip
    assert a.read_bytes() == b.read_bytes()
    doc = json.loads(a.read_text())
    assert doc["logs"]["count"] == 3 and len(doc["logs"]["digest"]) == 64
    values = {tuple(m[c] for c in ("experiment", "controller", "condition", "metric", "statistic")):
              m["value"] for m in doc["metrics"]}  # fmt: skip
    for row in df.itertuples(index=False):
        v = values[(row.experiment, row.controller, row.condition, row.metric, row.statistic)]
        assert (v is None and pd.isna(row.value)) or v == row.value  # bit-exact round trip
    assert not list(tmp_path.glob(".*.tmp"))


def test_relative_change_edge_cases() -> None:
    base = ("exp1", "geo", "nominal", "dx", "mean")
    assert Drift(*base, "value", 0.0, 1e-3).relative_change == float("inf")
    assert Drift(*base, "value", 2.0, 1.0).relative_change == -0.5
    assert Drift(*base, "missing", 2.0, None).relative_change is None
    table = format_diff_table([Drift(*base, "missing", 2.0, None)])
    assert table.splitlines()[2].split()[-3:] == ["2", "-", "-"]
