"""The README's first command: where its outputs land, and that no source folder is in the way."""

from __future__ import annotations

import shlex
import subprocess
from pathlib import Path

import pytest
from readme_blocks import first_bash_block, report_out_dir

from fahex_analysis.cli.report import build_parser

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _out_dirs(block: str) -> list[Path]:
    outs = []
    for command in block.split("&&"):
        words = shlex.split(command)
        if "--out" in words:
            outs.append(Path(words[words.index("--out") + 1]))
    return outs


def test_first_block_outputs_do_not_collide_with_tracked_files() -> None:
    block = first_bash_block(README)
    outs = _out_dirs(block)
    assert outs, "the first command writes nothing?"
    listing = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if listing.returncode != 0:
        pytest.skip("not a git checkout")
    tracked_tops = {line.split("/", 1)[0] for line in listing.stdout.splitlines()}
    for out in outs:
        assert out.parts[0] not in tracked_tops, f"{out} is inside a tracked source folder"


def test_readme_says_where_the_report_lands() -> None:
    out = report_out_dir(first_bash_block(README))
    assert f"`./{out}/`" in README


def test_report_default_out_is_not_a_source_folder() -> None:
    default = build_parser().parse_args(["logs"]).out
    assert not (ROOT / default).exists() or (ROOT / default / ".fahex-report").exists()
    assert default.parts[0] not in {"report", "ingest", "replay", "metrics", "fahex_analysis"}
