"""A cached re-report does not re-hash unchanged logs, and never trusts a changed one.

The hash of each input is remembered by its stat identity (device, inode, size, mtime, ctime);
any write changes the identity, so a changed log is hashed (and ingested) anew.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest

from fahex_analysis.ingest import load
from fahex_analysis.ingest.load import DIGEST_MEMO, load_flightlog

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "samples" / "exp2_indi_nominal_run01.mcap"


def _count_digests(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    calls: list[Path] = []
    real = load._digest

    def counting(path: Path) -> tuple[int, str]:
        calls.append(path)
        return real(path)

    monkeypatch.setattr(load, "_digest", counting)
    return calls


def test_unchanged_log_is_hashed_once_changed_log_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = tmp_path / SAMPLE.name
    shutil.copyfile(SAMPLE, log)
    cache = tmp_path / "cache"
    calls = _count_digests(monkeypatch)
    first = load_flightlog(log, cache_dir=cache)
    second = load_flightlog(log, cache_dir=cache)
    assert len(calls) == 1  # the second load found the hash in the memo
    want = hashlib.sha256(log.read_bytes()).hexdigest()
    assert first.provenance.sources[0].sha256 == second.provenance.sources[0].sha256 == want
    # Same size, same mtime, one byte different: ctime moved, so it is hashed again.
    stat = log.stat()
    data = bytearray(log.read_bytes())
    data[-10] ^= 1
    log.write_bytes(bytes(data))
    os.utime(log, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert log.stat().st_size == stat.st_size and log.stat().st_mtime_ns == stat.st_mtime_ns
    third_sources = load._source(log, cache / DIGEST_MEMO)
    assert len(calls) == 2
    assert third_sources.sha256 == hashlib.sha256(bytes(data)).hexdigest() != want


def test_a_damaged_memo_entry_costs_a_rehash_not_a_wrong_hash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    log = tmp_path / SAMPLE.name
    shutil.copyfile(SAMPLE, log)
    memo = tmp_path / "memo"
    good = load._source(log, memo)
    for entry in memo.iterdir():
        entry.write_text("12 not-a-hash\n")
    calls = _count_digests(monkeypatch)
    again = load._source(log, memo)
    assert len(calls) == 1 and again.sha256 == good.sha256
