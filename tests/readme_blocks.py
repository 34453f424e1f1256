"""Read the README's first command block; shared by the README test and `.ci/run`."""

from __future__ import annotations

import re
import shlex
from pathlib import PurePosixPath


def first_bash_block(readme: str) -> str:
    """The first fenced ``bash`` block of the README, as one command line."""
    match = re.search(r"```bash\n(.*?)```", readme, re.DOTALL)
    if match is None:
        raise ValueError("README.md has no ```bash block")
    return match.group(1).strip()


def report_out_dir(block: str) -> PurePosixPath:
    """The ``--out`` folder of the block's ``fahex-report`` command (relative to the clone)."""
    for command in block.split("&&"):
        words = shlex.split(command)
        if words and words[0] == "fahex-report":
            if "--out" not in words:
                raise ValueError("the README's fahex-report command has no --out")
            return PurePosixPath(words[words.index("--out") + 1])
    raise ValueError("the README's first block runs no fahex-report")
