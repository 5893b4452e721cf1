"""Benchmark of cut + flatten (`stages.cut.run` then `stages.flatten.run`) at ~10k and ~50k faces.

Cases:
* ``torus``: a genus-1 square-section torus (piecewise developable, every corner vertex a seam),
  sized to the face count;
* ``spot``: the bundled spot mesh coarsened to 1/16 of the face count, a short develop run, then
  4-1 midpoint subdivided twice (seams where the develop energy is high).  ``--fast`` skips it (it runs develop first).

Prints one line per case: faces, pieces, splits, stretch p95/max, overlap, seam mismatch, seconds of
cut, flatten, and of a single BFF solve on the cut mesh.  A full run (no ``--fast``, no ``--only``)
writes ``benchmarks/records/flatten.json``: one case per line with every figure printed.

    python benchmarks/bench_flatten.py [--fast]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.artifacts import MeshArtifact  # noqa: E402
from pipeline.engine import StageContext  # noqa: E402
from pipeline.geometry.parameterization.bff import bff_flatten  # noqa: E402
from pipeline.geometry.core.quantities import angle_defect  # noqa: E402


def square_torus(n: int, sub: int, R: float = 3.0, a: float = 1.0):
    corners = np.array([(R + a, -a), (R + a, a), (R - a, a), (R - a, -a)])
    sec = np.vstack([corners[i] + (corners[(i + 1) % 4] - corners[i]) * s / sub for i in range(4) for s in range(sub)])
    ns = len(sec)
    t = 2 * np.pi * np.arange(n) / n
    V = np.array([(sec[q, 0] * np.cos(tt), sec[q, 0] * np.sin(tt), sec[q, 1]) for tt in t for q in range(ns)])
    j, q = np.meshgrid(np.arange(n), np.arange(ns), indexing="ij")
    idx = lambda jj, qq: (jj % n) * ns + (qq % ns)
    a0, b0, c0, d0 = idx(j, q), idx(j + 1, q), idx(j + 1, q + 1), idx(j, q + 1)
    F = np.concatenate([np.stack([a0, c0, b0], -1).reshape(-1, 3), np.stack([a0, d0, c0], -1).reshape(-1, 3)])
    return V, F.astype(np.int64)


def developed(V, F):
    return MeshArtifact(V=V, F=F, vertex_fields={"energy": np.abs(angle_defect(V, F)),
                                                 "ruling": np.tile([1.0, 0, 0], (len(V), 1))})


def spot_developed(faces: int, cache: Path | None = None):
    """The spot case's developed mesh; with ``cache`` it is saved there once and loaded afterwards (the
    develop run takes longer than what is timed)."""
    if cache is not None and (cache / f"spot_{faces}").exists():
        return MeshArtifact.load(cache / f"spot_{faces}")
    from pipeline.io import read_mesh
    from pipeline.geometry.core.subdivision import midpoint_subdivide
    from stages import coarsen, develop

    loaded = read_mesh(ROOT / "tests" / "data" / "spot.obj")
    with tempfile.TemporaryDirectory(prefix="devfab-bench-flatten-") as tmp:
        ctx = StageContext(workdir=Path(tmp), quiet=True)
        c = coarsen.run({"input": MeshArtifact(V=loaded.V, F=loaded.F)}, coarsen.Config(target_faces=faces // 16), ctx)
        d = develop.run({"coarsen": c}, develop.Config(rounds=[{"max_iterations": 150}]), ctx)
    V, F, fields = np.asarray(d.V), np.asarray(d.F), dict(d.vertex_fields)
    for _ in range(2):
        V, F, fields = midpoint_subdivide(V, F, fields)
    r = np.asarray(fields["ruling"])
    fields["ruling"] = r / np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-300)
    art = MeshArtifact(V=V, F=F, vertex_fields=fields)
    if cache is not None:
        art.save(cache / f"spot_{faces}")
    return art


def run_case(name, dev, cut_cfg, size: str) -> dict:
    """Print one line and return the case's figures."""
    from stages import cut, flatten

    with tempfile.TemporaryDirectory(prefix="devfab-bench-flatten-") as tmp:
        ctx = StageContext(workdir=Path(tmp), quiet=True)
        t0 = time.perf_counter()
        c = cut.run({"develop": dev}, cut.Config(**cut_cfg), ctx)
        t1 = time.perf_counter()
        out = flatten.run({"cut": c}, flatten.Config(), ctx)
        t2 = time.perf_counter()
        bff_flatten(c.V, c.F, c.vertex_fields["source_vertex"])
        t3 = time.perf_counter()
    m = out.metrics
    print(f"{name:6s} faces {len(dev.F):6d}  pieces {int(m['pieces']):3d}  splits {int(m['splits']):3d}  "
          f"stretch p95 {m['stretch_p95']:.4f} max {m['stretch_max']:.4f}  overlap {m['overlap_area_fraction']:.1e}  "
          f"mismatch {m['seam_mismatch_max']:.1e}  cut {t1 - t0:5.2f} s  flatten {t2 - t1:5.2f} s  "
          f"(one BFF solve {t3 - t2:4.2f} s)  cut+flatten {t2 - t0:5.2f} s", flush=True)
    return {"case": f"{name} {size}", "faces": len(dev.F), "pieces": int(m["pieces"]),
            "splits": int(m["splits"]), "stretch_p95": float(m["stretch_p95"]), "stretch_max": float(m["stretch_max"]),
            "overlap_area_fraction": float(m["overlap_area_fraction"]),
            "seam_mismatch_max": float(m["seam_mismatch_max"]), "cut_seconds": round(t1 - t0, 3),
            "flatten_seconds": round(t2 - t1, 3), "bff_solve_seconds": round(t3 - t2, 3),
            "cut_flatten_seconds": round(t2 - t0, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help="torus cases only")
    ap.add_argument("--cache", type=Path, default=None, help="keep the developed spot meshes in this folder")
    ap.add_argument("--only", choices=("torus", "spot"), default=None, help="run one family of cases")
    args = ap.parse_args(argv)
    records = []
    if args.only != "spot":
        for size, n, sub in (("10k", 160, 8), ("50k", 180, 36)):   # 2·n·4·sub faces: 10 240, 51 840; defects ±2π/n
            V, F = square_torus(n, sub)
            records.append(run_case("torus", developed(V, F), dict(epsilon=1e-6, drop_lowest_fraction=0), size))
    if not args.fast and args.only != "torus":
        for faces in (10_000, 50_000):
            records.append(run_case("spot", spot_developed(faces, args.cache), dict(), f"{faces // 1000}k"))
    if not args.fast and args.only is None:
        write_record("flatten", records)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
