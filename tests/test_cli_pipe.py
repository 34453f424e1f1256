"""A reader that goes away (``fahex-… | head``) ends a command quietly, as a shell tool ends."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

_SCRIPT = """
import argparse
from fahex_analysis.cli.common import run_command

def body(args):
    print("first line", flush=True)
    raise BrokenPipeError(32, "Broken pipe")

raise SystemExit(run_command("fahex-x", argparse.ArgumentParser(), body, []))
"""


def test_broken_pipe_is_exit_141_without_an_internal_error() -> None:
    done = subprocess.run(
        [sys.executable, "-c", _SCRIPT], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 141, done.stderr
    assert done.stdout == "first line\n"
    assert done.stderr == ""  # no "internal error", no "Exception ignored" at exit


def test_real_command_cut_by_head_says_no_internal_error(tmp_path: Path) -> None:
    # Progress lines go on while the reader is gone: the command must not report a bug.
    cmd = f"fahex-ingest data/samples/*.mcap --out {tmp_path / 'out'} 2>&1 | head -c 1 >/dev/null"
    done = subprocess.run(
        ["bash", "-c", cmd + "; echo ${PIPESTATUS[0]}"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert done.stdout.strip() in ("0", "141"), done.stdout + done.stderr
