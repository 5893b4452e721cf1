"""Time the mesh core (topology, quantities, io, closest points, the piece layout of a cut net) on the Stanford
bunny, one line per case.

Usage: ``python benchmarks/bench_mesh_core.py [mesh.obj] [--repeat N]``.  Prints
``case  best_ms``; the best of N runs (default 5) is reported.  On the default mesh it writes
``benchmarks/records/mesh_core.json`` (one case per line; another mesh prints only).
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
from pipeline import io  # noqa: E402
from pipeline.geometry.core import topology as M  # noqa: E402
from pipeline.geometry.core.mesh import Mesh  # noqa: E402
from pipeline.geometry.core.report import mesh_report  # noqa: E402
from pipeline.geometry.core import quantities as Q  # noqa: E402
from pipeline.geometry.core.distance import MeshDistance  # noqa: E402
from pipeline.geometry.parameterization.pieces import piece_layout  # noqa: E402

DEFAULT = ROOT / "tests" / "data" / "bunny.obj"


def bench(name, fn, repeat):
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return name, best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("mesh", nargs="?", default=str(DEFAULT))
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    V, F, _ = io.read_mesh(a.mesh)
    n = len(V)
    E, _ = M.unique_edges(F)
    rng = np.random.default_rng(0)
    Fflip = F.copy()
    sel = rng.random(len(F)) < 0.5
    Fflip[sel] = Fflip[sel][:, ::-1]
    # closest points: 100 k points within a few edge lengths of the surface (as the pipeline queries)
    h = float(Q.unique_edge_lengths(V, E).mean())
    near = V[rng.integers(0, n, 100_000)] + rng.normal(scale=2 * h, size=(100_000, 3))
    md = MeshDistance(V, F)
    md.query(near[:10])         # compiled kernels loaded before timing
    # a cut net shattered into single triangles (the flatten stage's last resort on a surface far from
    # developable): every face its own piece, glued to its neighbours through the source map
    shattered, source = np.arange(3 * len(F)).reshape(-1, 3), F.ravel()
    cases = [
        ("io.read_mesh", lambda: io.read_mesh(a.mesh)),
        ("report.mesh_report", lambda: mesh_report(V, F)),
        ("mesh.unique_edges", lambda: M.unique_edges(F)),
        ("mesh.edge_faces", lambda: M.edge_faces(F)),
        ("mesh.nonmanifold_edges", lambda: M.nonmanifold_edges(F)),
        ("mesh.boundary_edges", lambda: M.boundary_edges(F)),
        ("mesh.boundary_vertex_mask", lambda: M.boundary_vertex_mask(F, n)),
        ("mesh.boundary_loops", lambda: M.boundary_loops(F)),
        ("mesh.boundary_loops(every face a piece)", lambda: M.boundary_loops(shattered)),
        ("pieces.piece_layout(every face a piece)", lambda: piece_layout(shattered, len(source), source)),
        ("mesh.vertex_stars", lambda: M.vertex_stars(F, n)),
        ("mesh.valence", lambda: M.valence(F, n)),
        ("mesh.nonmanifold_vertices", lambda: M.nonmanifold_vertices(F, n)),
        ("mesh.connected_components", lambda: M.connected_components(F, n)),
        ("mesh.euler_characteristic", lambda: M.euler_characteristic(F, n)),
        ("mesh.genus", lambda: M.genus(F, n)),
        ("mesh.is_consistently_oriented", lambda: M.is_consistently_oriented(F)),
        ("mesh.orient_consistently(50% flipped)", lambda: M.orient_consistently(Fflip)),
        ("quantities.face_areas", lambda: Q.face_areas(V, F)),
        ("quantities.face_normals", lambda: Q.face_normals(V, F)),
        ("quantities.corner_edge_lengths", lambda: Q.corner_edge_lengths(V, F)),
        ("quantities.corner_angles", lambda: Q.corner_angles(V, F)),
        ("quantities.angle_defect", lambda: Q.angle_defect(V, F)),
        ("quantities.vertex_areas(voronoi)", lambda: Q.vertex_areas(V, F, "voronoi")),
        ("quantities.vertex_areas(barycentric)", lambda: Q.vertex_areas(V, F, "barycentric")),
        ("quantities.vertex_normals", lambda: Q.vertex_normals(V, F)),
        ("quantities.unique_edge_lengths", lambda: Q.unique_edge_lengths(V, E)),
        ("quantities.dihedral_angles", lambda: Q.dihedral_angles(V, F)),
        ("quantities.angle_statistics", lambda: Q.angle_statistics(V, F)),
        ("Mesh(...) all cached properties", lambda: _all_props(V, F)),
        ("distance.MeshDistance(...) build", lambda: MeshDistance(V, F)),
        ("distance.MeshDistance.query(100k near points)", lambda: md.query(near)),
        ("distance.MeshDistance.query(100 near points)", lambda: md.query(near[:100])),
    ]
    print(f"# {Path(a.mesh).name}: n={n} vertices, m={len(F)} faces, best of {a.repeat}")
    records = []
    for name, fn in cases:
        name, t = bench(name, fn, a.repeat)
        print(f"{name:<42s} {1e3 * t:9.2f} ms", flush=True)
        records.append({"case": name, "best_ms": round(1e3 * t, 4)})
    if Path(a.mesh).resolve() == DEFAULT.resolve():
        write_record("mesh_core", records, mesh=Path(a.mesh).name, vertices=n, faces=len(F), repeat=a.repeat)


def _all_props(V, F):
    m = Mesh(V, F)
    for p in ("edges", "edge_faces", "areas", "normals", "angles", "defect", "dihedrals",
              "boundary_loops", "stars", "components", "genus", "vertex_areas", "bbox_diagonal"):
        getattr(m, p)


if __name__ == "__main__":
    main()
