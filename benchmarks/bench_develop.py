"""Whole-stage benchmark of the develop stage: the shipped configs on the test meshes (tests/data).

Cases: ``configs/approximate.yaml`` on ``spot.obj`` and ``bunny.obj`` (coarsened to ~1.5k faces,
flowed, 4-1 subdivided to ~6k, flowed, seam-aware polish and snap) and ``configs/design.yaml`` (the
99-face vase cage through three subdivisions). Each case is a real ``devfab run --force`` in a
temporary output folder; the figures come from its manifest. Prints the load average, then two
lines per case: develop-stage wall seconds, faces in/out, DAF after the pure flow / before the snap
/ final, symmetric Hausdorff and mean distance to the stage input (% of the bounding-box diagonal),
minimum corner angle, inverted / opposed faces and folded edges, optimiser steps and
energy+gradient evaluations; then where the curvature sits (curved vertices |K| ≥ 1e-3: % on seam
curves (≥ 2 curved neighbours), % isolated cones, % of |K| on isolated vertices, connected curved
components), the share of flat vertices that are hinges, and the cov energy at start / after the
pure flow / end. Time per energy+gradient evaluation is benchmarks/bench_energies.py; what the
numbers decided: docs/decisions.md, Develop.

Measured (2-core machine, load ~0.8, nice 10; 2026-12-14, after the seam-aware finish):

    spot    develop 22.4 s  1564->6220 faces  DAF flow 0.493 / pre-snap 0.579 / final 0.883
            Hausdorff 1.96 %  min angle 3.00°  curved 464: 86 % on curves, 0.0 % isolated, 32 components
            cov 91.1 -> 11.9 (flow) -> 47.1   (old finish: DAF 0.900, 60 % / 15 % isolated, 100 components,
            cov -> 27.2, 18 s)
    bunny   develop 17.6 s  1542->6156 faces  DAF 0.569 / 0.663 / 0.879  Hausdorff 2.26 %  min angle 3.00°
            curved 423: 85 % on curves, 0.2 % isolated, 29 components  cov 79.7 -> 8.7 -> 23.8
            (old: DAF 0.907, 55 % / 15 %, 96 components, cov -> 17.3, 15 s)
    design  develop  8.9 s  99->6336 faces  DAF 0.861 / 0.872 / 0.938  Hausdorff 3.34 %  min angle 11.0°
            curved 231: 98 % on curves, 6 components  (old: DAF 0.971, 108 isolated cones, 0 % on curves)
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
MESHES = ROOT / "tests" / "data"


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
        if "seam_curve_fraction" in m:
            print(f"{'':7s} DAF flow {m.get('flow_daf', float('nan')):.3f} / pre-snap {m.get('presnap_daf', float('nan')):.3f} "
                  f"/ final {m['daf']:.3f}  curved {int(m['curved_vertices'])}: on curves "
                  f"{100 * m['seam_curve_fraction']:.0f} %, isolated {100 * m['isolated_fraction']:.1f} % "
                  f"(|K| share {100 * m['isolated_K_fraction']:.1f} %), components {int(m['curved_components'])}  "
                  f"flat hinges {100 * m['flat_hinge_fraction']:.0f} %  cov {m['start_cov']:.1f} -> "
                  f"{m.get('flow_cov', float('nan')):.1f} (flow) -> {m['end_cov']:.1f}", flush=True)


if __name__ == "__main__":
    main()
