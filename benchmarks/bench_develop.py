"""Whole-stage benchmark of the develop stage (issue 4): the shipped configs on the shared meshes.

Cases: ``configs/approximate.yaml`` on ``spot.obj`` and ``bunny.obj`` (coarsened to ~1.5k faces,
flowed, 4-1 subdivided to ~6k, flowed, polished, snapped) and ``configs/design.yaml`` (the 99-face
vase cage through three subdivisions). Each case is a real ``devfab run --force`` in a temporary
output folder; the figures come from its manifest. Prints the load average, then one line per
case: develop-stage wall seconds, faces in/out, DAF, symmetric Hausdorff and mean distance to the
stage input (% of the bounding-box diagonal), minimum corner angle, inverted / opposed faces and
folded edges, optimiser steps and energy+gradient evaluations. Time per energy+gradient evaluation
is benchmarks/bench_energies.py.

Usage: python benchmarks/bench_develop.py [--meshes DIR] [--only spot,bunny,design]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESHES = Path("/work/shared/meshes")


def cases(meshes: Path):
    return [
        ("spot", ROOT / "configs" / "approximate.yaml", meshes / "spot.obj"),
        ("bunny", ROOT / "configs" / "approximate.yaml", meshes / "bunny.obj"),
        ("design", ROOT / "configs" / "design.yaml", None),
    ]


def run_case(config: Path, mesh: Path | None, out: Path) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(config), "--out", str(out), "--until", "develop",
           "--quiet", "--force"]
    if mesh is not None:
        cmd += ["--input", str(mesh)]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    total = time.perf_counter() - t
    manifest = next(out.glob("*/manifest.json"))
    return json.loads(manifest.read_text()), total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", type=Path, default=MESHES)
    ap.add_argument("--only", default="spot,bunny,design")
    args = ap.parse_args()
    wanted = set(args.only.split(","))
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} cores")
    for name, config, mesh in cases(args.meshes):
        if name not in wanted:
            continue
        with tempfile.TemporaryDirectory() as tmp:
            manifest, total = run_case(config, mesh, Path(tmp))
        st = manifest["stages"]["develop"]
        m = st["metrics"]
        print(f"{name:7s} {config.name:16s} develop {st['seconds']:6.1f} s (run {total:5.1f} s)  "
              f"faces {int(m['faces_in'])}->{int(m['faces'])}  DAF {m['daf']:.3f}  "
              f"Hausdorff {100 * m['hausdorff_over_diag']:.2f} %  mean {100 * m['mean_distance_over_diag']:.2f} %  "
              f"min angle {m['min_angle_deg']:.2f}°  inverted {int(m['inverted_faces'])}  "
              f"opposed {int(m['opposed_faces'])}  folded {int(m['folded_edges'])}  "
              f"steps {int(m['steps'])}  evals {int(m['evaluations'])}", flush=True)


if __name__ == "__main__":
    main()
