"""Benchmark of the coarsen core (`pipeline.geometry.remeshing.coarsen.coarsen_mesh`).

Prints one line per case: faces, min corner angle, share of corner angles in [30°, 90°],
symmetric Hausdorff distance over the bounding-box diagonal (vertex-sampled, and "dense": also
edge midpoints and face centroids), boundary loops, genus, wall seconds of coarsen_mesh.
Writes ``benchmarks/records/coarsen.json`` (one case per line) when every mesh was found.

    python benchmarks/bench_coarsen.py [--meshes DIR]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.geometry.core.distance import hausdorff_distance  # noqa: E402
from pipeline.geometry.remeshing.coarsen import coarsen_mesh  # noqa: E402

CASES = [("bunny.obj", 3000), ("mountain.obj", 3000), ("spot.obj", 1500)]


def load(path: Path):
    import trimesh

    m = trimesh.load(str(path), process=False, force="mesh")
    # weld by position only (spot.obj carries UVs whose seams would otherwise split vertices)
    m.merge_vertices(merge_tex=True, merge_norm=True)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default=str(ROOT / "tests" / "data"),
                    help="folder with bunny.obj, mountain.obj, spot.obj")
    args = ap.parse_args(argv)
    folder = Path(args.meshes)
    print(f"{'case':<22}{'faces':>7}{'min_angle':>11}{'share30_90':>12}{'haus/diag':>11}{'dense':>9}{'loops':>7}{'genus':>7}{'seconds':>9}")
    records, missing = [], 0
    for name, target in CASES:
        path = folder / name
        if not path.exists():
            print(f"{name}->{target}: missing {path}")
            missing += 1
            continue
        V, F = load(path)
        t0 = time.perf_counter()
        Vc, Fc, info = coarsen_mesh(V, F, target_faces=target)
        dt = time.perf_counter() - t0
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        h = hausdorff_distance(V, F, Vc, Fc) / diag
        hd = hausdorff_distance(V, F, Vc, Fc, dense=True) / diag
        print(f"{name + '->' + str(target):<22}{info['faces']:>7d}{info['min_angle_deg']:>11.2f}"
              f"{info['share_30_90']:>12.4f}{h:>11.4%}{hd:>9.3%}{info['boundary_loops']:>7d}{info['genus']:>7d}{dt:>9.2f}",
              flush=True)
        records.append({"case": f"{name}->{target}", "target_faces": target, "faces_in": len(F),
                        "faces": int(info["faces"]), "min_angle_deg": float(info["min_angle_deg"]),
                        "share_30_90": float(info["share_30_90"]), "hausdorff_over_diag": h,
                        "dense_hausdorff_over_diag": hd, "boundary_loops": int(info["boundary_loops"]),
                        "genus": int(info["genus"]), "seconds": round(dt, 3)})
    if not missing:
        write_record("coarsen", records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
