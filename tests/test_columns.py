"""Columns, the numpy form ingest works in: what it writes reads back as the DataFrame it means.

fahex-ingest builds no DataFrame (pandas costs more to import than a short log costs to ingest);
the tables other stages read are the Parquet files it writes. These tests pin that the Parquet
round trip and the timeline cleaning give the same tables as the DataFrame forms would.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from fahex_analysis.columns import Columns
from fahex_analysis.flightlog import Provenance
from fahex_analysis.ingest import timeline
from fahex_analysis.ingest.load import _write_parquet
from fahex_analysis.ingest.timeline import clean_columns_stats


def _mixed(n: int, rng: np.random.Generator) -> Columns:
    names = np.array(["start", "load_on", None, "load_off", np.nan] * n, dtype=object)[:n]
    return Columns(
        {
            "t": np.linspace(0.0, 1.0, n),
            "rotor": np.tile(np.arange(1, 7, dtype=np.int64), n)[:n],
            "speed": np.where(rng.random(n) < 0.2, np.nan, rng.random(n)),
            "f32": rng.random(n).astype(np.float32),
            "saturated": rng.random(n) < 0.5,
            "name": names,
            "controller": np.array(["geo", "indi"] * n)[:n],  # numpy unicode, as converters give
            "const": np.array(["indi"] * n, dtype=object),  # one string in every row
            "detail": np.array(["größe 5 µm", "", "nul\x00", "ok"] * n)[:n],  # UTF-8, empty, NUL
        }
    )


@pytest.mark.parametrize("n", [0, 1, 7, 1000])
def test_parquet_written_from_columns_reads_back_as_to_pandas(tmp_path: Path, n: int) -> None:
    table = _mixed(n, np.random.default_rng(n))
    _write_parquet(table, tmp_path / "t.parquet")
    back = pd.read_parquet(tmp_path / "t.parquet")
    expected = table.to_pandas()
    # An empty object column has no values to infer pandas' str dtype from: dtypes only for n > 0.
    pd.testing.assert_frame_equal(back, expected, check_exact=True, check_dtype=n > 0)
    # Missing strings stay missing (not the text "nan" or "None"), present ones are unchanged.
    if n:
        assert back["name"].isna().tolist() == [v is None or v != v for v in table["name"]]
        assert back["controller"].tolist() == table["controller"].tolist()


def test_from_pandas_and_back_is_identity() -> None:
    frame = _mixed(50, np.random.default_rng(1)).to_pandas()
    pd.testing.assert_frame_equal(Columns.from_pandas(frame).to_pandas(), frame, check_exact=True)


def test_columns_reject_ragged_and_2d() -> None:
    table = Columns({"t": np.arange(3.0)})
    with pytest.raises(ValueError, match="table has 3"):
        table["x"] = np.arange(4.0)
    with pytest.raises(ValueError, match="1-D"):
        table["y"] = np.zeros((3, 2))
    table["z"] = 0.5  # a scalar fills the column
    assert table["z"].tolist() == [0.5, 0.5, 0.5]


def _messy_esc(rng: np.random.Generator, backwards: bool = True) -> pd.DataFrame:
    """Long-form ESC rows with backwards time, duplicates per rotor, Inf, NaN and a missing key.

    Without ``backwards`` every rotor's stamps are in order: duplicates are then found per
    rotor by neighbours, not by one sort of the table (another code path).
    """
    n = 400
    t_ns = np.repeat(np.arange(n // 4, dtype=np.int64) * 2_000_000, 4)
    if backwards:
        t_ns[50:60] = t_ns[50:60][::-1]
    rotor = np.tile(np.array([1, 2, 3, 4], dtype=np.float64), n // 4)
    rotor[77] = np.nan
    speed = rng.uniform(100.0, 600.0, n)
    speed[[5, 9]] = np.inf
    speed[[11, 300]] = np.nan
    speed[12] = -5.0  # impossible rotor speed
    frame = pd.DataFrame({"t_ns": t_ns, "rotor": rotor, "speed": speed, "voltage": 16.0})
    if not backwards:  # copies right after their originals: each rotor stays in order
        rows = np.insert(np.arange(n), [4, 41, 42, 78], [3, 40, 41, 77])
        return frame.iloc[rows].reset_index(drop=True)
    return pd.concat([frame, frame.iloc[[3, 40, 41]]], ignore_index=True)  # exact duplicates


def _reference_clean(name: str, frame: pd.DataFrame) -> tuple[pd.DataFrame, tuple[float, ...]]:
    """The DataFrame cleaning ingest used before Columns (sort, de-duplicate, Inf → NaN, counts).

    Kept here as the oracle: groups and duplicates by pandas' own ``groupby``/``duplicated``.
    """
    frame = frame.reset_index(drop=True)
    key = timeline.GROUP_KEYS.get(name)
    key = key if key in frame.columns else None
    if key is None:
        backwards = timeline._count_backwards(frame["t_ns"].to_numpy())
    else:
        groups = frame.groupby(key)["t_ns"]
        backwards = sum(timeline._count_backwards(g.to_numpy()) for _, g in groups)
    if backwards:
        frame = frame.sort_values("t_ns", kind="mergesort").reset_index(drop=True)
    subset = ["t_ns"] if key is None else ["t_ns", key]
    duplicated = frame.duplicated(subset=subset, keep="first").to_numpy()
    frame = frame.loc[~duplicated].reset_index(drop=True)
    numeric = [c for c in frame.columns if c != "t_ns" and frame[c].dtype.kind == "f"]
    values = frame[numeric].to_numpy(dtype=np.float64, copy=True)
    values[np.isinf(values)] = np.nan
    frame[numeric] = values
    bad = np.isnan(values)
    nan_rows = int(np.count_nonzero(np.any(bad[:, ~np.all(bad, axis=0)], axis=1)))
    gaps: tuple[float, ...] = ()
    if name not in timeline.IRREGULAR_TABLES:
        if key is None:
            gaps = timeline._gaps_and_drops(frame["t_ns"].to_numpy())
        else:
            per = [timeline._gaps_and_drops(g.to_numpy()) for _, g in frame.groupby(key)["t_ns"]]
            gaps = (
                sum(p[0] for p in per),
                sum(p[1] for p in per),
                float(np.nanmedian([p[2] for p in per])),
                float(np.nanmax([p[3] for p in per])),
            )
    return frame, (backwards, int(np.count_nonzero(duplicated)), nan_rows, *gaps)


@pytest.mark.parametrize("backwards", [True, False])
@pytest.mark.parametrize("name", ["esc", "imu", "events"])
def test_cleaning_columns_equals_the_dataframe_cleaning(name: str, backwards: bool) -> None:
    frame = _messy_esc(np.random.default_rng(3), backwards)
    if name == "imu":
        frame = frame.drop(columns=["rotor"]).rename(columns={"speed": "gx"})
    if name == "events":
        frame = frame.assign(name=np.where(frame["rotor"] == 2, "a", "b")).drop(columns="rotor")
    expected, counts = _reference_clean(name, frame)
    prov = Provenance()
    cleaned, stats = clean_columns_stats(name, Columns.from_pandas(frame), prov)
    got = cleaned.to_pandas()
    if name == "esc":  # the one difference by design: impossible rotor speeds become NaN
        expected.loc[expected["speed"] < 0, "speed"] = np.nan
    pd.testing.assert_frame_equal(got, expected, check_exact=True, check_dtype=False)
    gaps = () if name in timeline.IRREGULAR_TABLES else (stats.gaps, stats.rate_drops)
    gaps += () if not gaps else (stats.rate_hz, stats.max_gap_s)
    assert (stats.backwards, stats.duplicates, stats.nan_samples, *gaps) == pytest.approx(counts)
    assert stats.duplicates and stats.nan_samples  # the case is messy
    assert bool(stats.backwards) == backwards
