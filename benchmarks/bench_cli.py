"""Time `devfab run` on the bundled example: first (computing) run and a fully cached rerun.

Prints one line per case; the cached rerun is also reported net of bare interpreter start-up.
Usage: python benchmarks/bench_cli.py [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="devfab-bench-"))
    run = [sys.executable, "-m", "pipeline.cli", "run", "--out", str(out), "--quiet"]
    startup = min(timed([sys.executable, "-c", "pass"]) for _ in range(3))
    first = timed(run)
    cached = min(timed(run) for _ in range(3))
    stages = json.loads((out / "default" / "manifest.json").read_text())["stages"]
    assert {r["status"] for r in stages.values()} == {"cached"}
    print(f"interpreter start-up          {startup:7.3f} s")
    print(f"devfab run (computing)        {first:7.3f} s   stages: {', '.join(stages)}")
    print(f"devfab run (all cached)       {cached:7.3f} s   net of start-up: {cached - startup:.3f} s")


if __name__ == "__main__":
    main()
