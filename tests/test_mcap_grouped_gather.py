"""Indexed MCAP chunks gathered in groups read exactly as chunk by chunk, damage included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest import mcap_walker
from fahex_analysis.ingest.ros_reader import read_ros_columns
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.samples import random_run_tables


def _log(tmp_path: Path) -> Path:
    path = tmp_path / "g.mcap"
    tables = random_run_tables(np.random.default_rng(5), 6.0)
    run = RunId("exp1", "geo", "nominal", 1)
    write_run_mcap(path, tables, run=run, metadata={}, start_ns=10**18, chunk_size=32 * 1024)
    return path


def _read(path: Path, monkeypatch: pytest.MonkeyPatch, limit: int) -> tuple[dict, Provenance]:
    monkeypatch.setattr(mcap_walker, "group_bytes_limit", lambda size: limit)
    prov = Provenance()
    tables = read_ros_columns(path, TopicMap(), prov, required=())
    return {name: cols.to_pandas() for name, cols in tables.items()}, prov


def _same(path: Path, monkeypatch: pytest.MonkeyPatch) -> Provenance:
    single, prov_single = _read(path, monkeypatch, 0)  # every group one chunk
    grouped, prov_grouped = _read(path, monkeypatch, 1 << 30)  # the whole file one group
    assert single.keys() == grouped.keys()
    for name in single:
        assert single[name].equals(grouped[name]), name
    assert prov_single.warnings == prov_grouped.warnings
    assert prov_single.repairs == prov_grouped.repairs
    assert prov_single.message_counts == prov_grouped.message_counts
    return prov_grouped


def _chunks(path: Path) -> list:
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and len(summary.chunk_indexes) > 8
    return list(summary.chunk_indexes)


def test_grouped_gather_equals_chunk_by_chunk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _log(tmp_path)
    _chunks(path)
    taken: list[bool] = []
    gather_group = mcap_walker.McapWalker._gather_group

    def counting(self: mcap_walker.McapWalker, group: list) -> bool:
        done = gather_group(self, group)
        if len(group) > 1:  # groups of one are the chunk-by-chunk read
            taken.append(done)
        return done

    monkeypatch.setattr(mcap_walker.McapWalker, "_gather_group", counting)
    prov = _same(path, monkeypatch)
    assert taken == [True]  # the grouped path did the work, in one group
    assert not prov.warnings


def test_grouped_gather_with_a_corrupt_chunk_and_a_bad_index_entry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _log(tmp_path)
    chunks = _chunks(path)
    data = bytearray(path.read_bytes())
    # A CRC failure in the third chunk: skipped, its messages counted lost.
    third = chunks[2]
    data[third.chunk_start_offset + third.chunk_length - 50] ^= 0xFF
    # A message index entry of the sixth chunk pointing one byte off: that group's records
    # fail the checks, so its chunks are gathered one by one (the damaged one by its headers).
    sixth = chunks[5]
    base = sixth.chunk_start_offset + sixth.chunk_length
    offset = next(iter(sixth.message_index_offsets.values()))
    entry = offset + 9 + 2 + 4 + 8  # record header, channel id, records length, first log time
    value = int.from_bytes(data[entry : entry + 8], "little")
    assert 0 < value < sixth.uncompressed_size and base < entry
    data[entry : entry + 8] = (value + 1).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    prov = _same(path, monkeypatch)
    assert prov.repairs.get("mcap.corrupt_chunks") == 1
