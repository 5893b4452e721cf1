"""Time `devfab run` on the bundled example: first (computing) run and a fully cached rerun.

Prints one line per case; the cached rerun is also reported net of bare interpreter start-up.
Writes ``benchmarks/records/cli.json`` (one case per line printed).
Usage: python benchmarks/bench_cli.py [--out DIR]
(with ``--out`` naming a folder that already holds a run, the first run is cached too: the record
says how many stages it computed)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
    return time.perf_counter() - t0


def stage_statuses(out: Path) -> dict[str, str]:
    stages = json.loads((out / "default" / "manifest.json").read_text())["stages"]
    return {name: rec["status"] for name, rec in stages.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="devfab-bench-"))
    run = [sys.executable, "-m", "pipeline.cli", "run", "--out", str(out), "--quiet"]
    startup = min(timed([sys.executable, "-c", "pass"]) for _ in range(3))
    first = timed(run)
    first_status = stage_statuses(out)
    cached = min(timed(run) for _ in range(3))
    status = stage_statuses(out)
    assert set(status.values()) == {"cached"}
    computed = sum(s == "ran" for s in first_status.values())
    print(f"interpreter start-up          {startup:7.3f} s")
    print(f"devfab run (computing)        {first:7.3f} s   stages: {', '.join(status)} ({computed} computed)")
    print(f"devfab run (all cached)       {cached:7.3f} s   net of start-up: {cached - startup:.3f} s")
    write_record("cli", [
        {"case": "interpreter start-up", "seconds": round(startup, 4)},
        {"case": "devfab run (computing)", "seconds": round(first, 3), "stages": len(status),
         "stages_computed": computed},
        {"case": "devfab run (all cached)", "seconds": round(cached, 4),
         "net_of_startup_seconds": round(cached - startup, 4), "stages": len(status)},
    ], repeats_cached=3, repeats_startup=3)


if __name__ == "__main__":
    main()
