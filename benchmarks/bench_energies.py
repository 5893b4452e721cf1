"""Time one energy+gradient evaluation of every developability energy.

Meshes: the bundled ``spot.obj`` (5,856 faces) and a ~50k-face spot (spot 4-1 subdivided twice,
randomly perturbed, then quadric-decimated to 50k faces, so valences are irregular).  The star
topology is precomputed once per mesh (as the flow does) and excluded from the per-evaluation
time; its build time is printed separately.  ``…@angle``: the enhanced energies with the
angle-weighted vertex normal (``vertex_normal="angle"``).  Prints one line per (mesh, energy): median and
minimum wall time and minimum process CPU time over repeated evaluations (on a shared machine
the minimum is the figure to compare; the load average is printed first).  A full run (without
``--quick``) writes ``benchmarks/records/energies.json``: one case per printed line (the topology
build of each mesh, then each energy on it).

Usage: python benchmarks/bench_energies.py [--repeats N] [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.geometry.developable import energies as D  # noqa: E402

SPOT = ROOT / "tests" / "data" / "spot.obj"


def spot_mesh() -> tuple[np.ndarray, np.ndarray]:
    """Positions and triangles of ``spot.obj`` (parsed directly: loaders that honour the texture
    coordinates split the vertices along UV seams, which would add boundaries)."""
    V, F = [], []
    for line in SPOT.read_text().splitlines():
        if line.startswith("v "):
            V.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            F.append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    return np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)


def spot_50k() -> tuple[np.ndarray, np.ndarray]:
    import fast_simplification

    V, F = spot_mesh()
    for _ in range(2):
        V, F = trimesh.remesh.subdivide(V, F)
    rng = np.random.default_rng(1)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    V = V + 0.05 * h * rng.standard_normal(V.shape)
    V2, F2 = fast_simplification.simplify(V, F, target_reduction=1.0 - 50000 / len(F))
    return np.asarray(V2, dtype=np.float64), np.asarray(F2, dtype=np.int64)


def bench(label: str, V: np.ndarray, F: np.ndarray, repeats: int) -> list[dict]:
    """Print and return one case for the topology build and one per energy."""
    t0 = time.perf_counter()
    topo = D.star_topology(F, len(V))
    t_topo = time.perf_counter() - t0
    val = np.diff(D.vertex_stars(F, len(V)).ptr)
    print(
        f"{label:10s} {len(F):6d} faces  topology build {1e3 * t_topo:8.2f} ms  "
        f"(active vertices {int(topo.active.sum())}/{len(V)}, valences {val.min()}-{val.max()})"
    )
    records = [{"case": f"{label} star_topology", "mesh": label, "faces": len(F), "vertices": len(V),
                "active_vertices": int(topo.active.sum()), "valence_min": int(val.min()),
                "valence_max": int(val.max()), "topology_build_ms": round(1e3 * t_topo, 3)}]
    cases = list(D.ENERGIES.items())
    # the angle-weighted vertex normal variants (exactly invariant to inserting a flat vertex)
    for name in ("cov_enhanced", "cov_enhanced_max"):
        cases.append((f"{name}@angle", lambda V, F, t, fn=D.ENERGIES[name]: fn(V, F, t, vertex_normal="angle")))
    for name, fn in cases:
        fn(V, F, topo)  # warm-up
        ts, cs = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            E, G = fn(V, F, topo)
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
        ts, cs = np.asarray(ts) * 1e3, np.asarray(cs) * 1e3
        print(
            f"{label:10s} {len(F):6d} faces  {name:17s} wall median {np.median(ts):8.2f} ms  "
            f"min {ts.min():8.2f} ms  cpu min {cs.min():8.2f} ms  E={E.sum():.6g}"
        )
        records.append({"case": f"{label} {name}", "mesh": label, "faces": len(F), "energy": name,
                        "repeats": repeats, "wall_median_ms": round(float(np.median(ts)), 3),
                        "wall_min_ms": round(float(ts.min()), 3), "cpu_min_ms": round(float(cs.min()), 3),
                        "energy_value": float(E.sum())})
    return records


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--quick", action="store_true", help="only the 6k-face mesh")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cpus")
    V, F = spot_mesh()
    records = bench("spot", V, F, args.repeats)
    if not args.quick:
        V, F = spot_50k()
        records += bench("spot-50k", V, F, max(3, args.repeats // 4))
        write_record("energies", records)


if __name__ == "__main__":
    main()
