"""Time operator assembly and one smoothing solve: ours (pipeline.geometry) vs libigl, same run.

Meshes: a bumpy torus grid (closed, curved everywhere) with about 10k and 100k faces, and 1M
faces with ``--large`` (assembly only, ≈ 1 min, < 4 GiB; add ``--large-solve`` for the 1M solve,
several minutes); ``--bunny`` adds the bunny (69k faces).
One line per case: ``mesh  faces  case  ours_s  libigl_s  ratio  peak_rss_GiB``.  Times are the
best of ``--repeat`` runs (1 at 1M faces).  The machine is shared, so expect ±30 % noise.

Cases: ``cotan`` (igl.cotmatrix), ``mass`` (igl.massmatrix, Voronoi), ``laplacian_energy``
(libigl has none: igl.cotmatrix + igl.massmatrix + the same scipy product), ``hessian``
(igl.hessian_energy), ``curved_hessian`` (igl.curved_hessian_energy), and the smoothing solve
``(Q + αM) u = αMV`` for the three coordinates with the curved Hessian, ours = splu with
MMD_AT_PLUS_A + SymmetricMode (factorised once, 3 right-hand sides) vs libigl's
``min_quad_with_fixed`` (Eigen sparse Cholesky); ``solve_spsolve`` times scipy's ``spsolve`` on
the same system for the record (in the libigl column).  Writes ``benchmarks/records/operators.json``
(one case per line: ``ours_seconds``, ``libigl_seconds`` or ``spsolve_seconds``, ``ratio``,
``peak_rss_gib``); ``--large`` and ``--bunny`` add their cases to it.

    python benchmarks/bench_operators.py [--large [--large-solve]] [--bunny] [--repeat 3]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.geometry import operators as ops  # noqa: E402
from pipeline.geometry.operators import smoothing as sm  # noqa: E402


def bumpy_torus(nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """Torus grid with ``2 nu nv`` faces and a small bump pattern (so curvature varies)."""
    u = 2 * np.pi * np.arange(nu) / nu
    v = 2 * np.pi * np.arange(nv) / nv
    U, W = np.meshgrid(u, v, indexing="ij")
    r = 0.35 * (1 + 0.08 * np.sin(5 * U) * np.sin(7 * W))
    x = (1 + r * np.cos(W)) * np.cos(U)
    y = (1 + r * np.cos(W)) * np.sin(U)
    z = r * np.sin(W)
    V = np.c_[x.ravel(), y.ravel(), z.ravel()]
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a = i * nv + j
    b = ((i + 1) % nu) * nv + j
    c = ((i + 1) % nu) * nv + (j + 1) % nv
    d = i * nv + (j + 1) % nv
    F = np.concatenate([np.c_[a.ravel(), b.ravel(), c.ravel()], np.c_[a.ravel(), c.ravel(), d.ravel()]])
    return V, F.astype(np.int64)


def best(f, repeat: int) -> float:
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return min(t)


def rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def line(name: str, faces: int, case: str, ours: float, theirs: float, theirs_key: str = "libigl_seconds") -> dict:
    """Print one line and return it as a record case."""
    rss = rss_gib()
    print(f"{name:8s} {faces:9d}  {case:18s} {ours:8.3f} {theirs:8.3f} {ours / theirs:6.2f}x {rss:6.2f}", flush=True)
    return {"case": f"{name} {faces} {case}", "mesh": name, "faces": faces, "operator": case,
            "ours_seconds": round(ours, 5), theirs_key: round(theirs, 5), "ratio": round(ours / theirs, 4),
            "peak_rss_gib": round(rss, 3)}


def run_mesh(name: str, V: np.ndarray, F: np.ndarray, repeat: int, solve: bool = True) -> list[dict]:
    import igl

    T = igl.MassMatrixType.MASSMATRIX_TYPE_VORONOI

    def igl_laplacian_energy():
        L = igl.cotmatrix(V, F)
        m = igl.massmatrix(V, F, T).diagonal()
        return L.T @ sp.diags(1.0 / m) @ L

    cases = [
        ("cotan", lambda: ops.cotan_laplacian(V, F), lambda: igl.cotmatrix(V, F)),
        ("mass", lambda: ops.mass_matrix(V, F), lambda: igl.massmatrix(V, F, T)),
        ("laplacian_energy", lambda: ops.laplacian_energy(V, F), igl_laplacian_energy),
        ("hessian", lambda: ops.hessian_energy(V, F), lambda: igl.hessian_energy(V, F)),
        (
            "curved_hessian",
            lambda: ops.curved_hessian_energy(V, F),
            lambda: igl.curved_hessian_energy(V, F),
        ),
    ]
    records = []
    for case, ours, theirs in cases:
        a = best(ours, repeat)
        b = best(theirs, repeat)
        records.append(line(name, len(F), case, a, b))

    if not solve:
        return records
    Q = ops.curved_hessian_energy(V, F)
    M = ops.mass_matrix(V, F)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    alpha = 0.1 / h**4
    A = (Q + alpha * M).tocsc()
    rhs = alpha * (M @ V)
    ours = best(lambda: sm.factorize(A)(rhs), repeat)
    empty_k = np.zeros(0, dtype=np.int64)
    empty_y = np.zeros((0, 3))
    theirs = best(lambda: igl.min_quad_with_fixed(A, -rhs, empty_k, empty_y), repeat)
    records.append(line(name, len(F), "solve_min_quad", ours, theirs))
    if len(F) <= 200_000:
        sps = best(lambda: spla.spsolve(A, rhs), 1)
        records.append(line(name, len(F), "solve_spsolve", ours, sps, theirs_key="spsolve_seconds"))
    return records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--large", action="store_true", help="also run the 1M-face case")
    ap.add_argument(
        "--large-solve",
        action="store_true",
        help="with --large, also time the 1M-face solve (ours ~2 min, libigl ~4.5 min here)",
    )
    ap.add_argument("--bunny", action="store_true", help="also run bunny.obj (69k faces)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    sizes = [(50, 100), (158, 316)] + ([(500, 1000)] if args.large else [])
    print(f"{'mesh':8s} {'faces':>9s}  {'case':18s} {'ours_s':>8s} {'libigl_s':>8s} {'ratio':>7s} {'rss_GiB':>6s}")
    records = []
    for nu, nv in sizes:
        V, F = bumpy_torus(nu, nv)
        big = len(F) > 500_000
        records += run_mesh("torus", V, F, 1 if big else args.repeat, solve=not big or args.large_solve)
    if args.bunny:
        import trimesh

        m = trimesh.load(ROOT / "tests" / "data" / "bunny.obj", process=False)
        records += run_mesh("bunny", np.asarray(m.vertices, float), np.asarray(m.faces, np.int64), args.repeat)
    write_record("operators", records, repeat=args.repeat)


if __name__ == "__main__":
    main()
