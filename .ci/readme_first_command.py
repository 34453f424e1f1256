"""Run the README's first command block exactly as written, then check the outputs it promises.

The block is read from README.md (the first fenced ``bash`` block), so CI and the README cannot
drift apart. The report folder is taken from the block's ``fahex-report … --out DIR``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from readme_blocks import first_bash_block, report_out_dir  # noqa: E402


def main() -> int:
    block = first_bash_block((ROOT / "README.md").read_text(encoding="utf-8"))
    out = ROOT / report_out_dir(block)
    print(f"README first command:\n  {block}", flush=True)
    start = time.monotonic()
    rc = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=ROOT).returncode
    elapsed = time.monotonic() - start
    print(f"README first command: exit {rc} after {elapsed:.0f} s", flush=True)
    if rc != 0:
        return 1
    expected = ["index.html", "metrics.json", "metrics.csv", "report.tex", "tables/table1.tex"]
    if shutil.which("pdflatex"):
        expected.append("report.pdf")
    missing = [name for name in expected if not (out / name).is_file()]
    if not any((out / "figures").glob("*.png")):
        missing.append("figures/*.png")
    if missing:
        print(f"README first command: {out} lacks {', '.join(missing)}", file=sys.stderr)
        return 1
    print(f"README first command: report in {out.relative_to(ROOT)} ({', '.join(expected)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
