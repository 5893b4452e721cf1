"""Benchmark of the cut stage core (`pipeline.geometry.parameterization.seams.cut_developed`) at ~10k and ~50k faces.

Prints one line per case: faces, genus, boundary loops, seam vertices, cut edges, cut length over
the bounding-box diagonal, wall seconds of the seam threshold + cut graph + materialisation + disk
checks (the per-vertex energy and rulings are computed beforehand, as the develop stage hands them
over, and are not timed).

Cases: the bunny (five holes) decimated to ~10k and ~50k faces, the mountain (one boundary, 50k
faces) as is, and a genus-1 square-section torus (piecewise developable) at ~10k and ~50k faces.
Writes ``benchmarks/records/cut.json`` (one case per line, with the epsilon and repeat count used)
when every mesh was found.

    python benchmarks/bench_cut.py [--meshes DIR] [--epsilon 0.01] [--repeat 3]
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
from pipeline.geometry.developable.energies import energy, ruling_directions  # noqa: E402
from pipeline.geometry.core.topology import boundary_loops, genus  # noqa: E402
from pipeline.geometry.parameterization.seams import cut_developed, cut_metrics  # noqa: E402
from stages import cut  # noqa: E402
from tests.meshdata import square_torus  # noqa: E402  (shared test data: a genus-1 developable)


def load_mesh(path: Path):
    """Vertices and faces of a mesh file through the pipeline's own loader."""
    from pipeline.io import read_mesh

    loaded = read_mesh(path)
    return loaded.V, loaded.F


def cases(folder: Path):
    from pipeline.geometry.remeshing.decimation import decimate_quadric

    bunny = folder / "bunny.obj"
    if bunny.exists():
        V, F = load_mesh(bunny)
        for target in (10_000, 50_000):
            Vd, Fd = decimate_quadric(V, F, target)
            yield f"bunny->{target // 1000}k", Vd, Fd
    mountain = folder / "mountain.obj"
    if mountain.exists():
        yield "mountain", *load_mesh(mountain)
    yield "square_torus_10k", *square_torus(420, 3)
    yield "square_torus_50k", *square_torus(1040, 6)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default=str(ROOT / "tests" / "data"))
    ap.add_argument("--epsilon", type=float, default=1e-2)
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = ap.parse_args(argv)
    settings = cut.cut_settings(cut.Config(epsilon=args.epsilon))
    print(f"{'case':<20}{'faces':>8}{'genus':>6}{'loops':>6}{'seams':>7}{'cut_edges':>10}{'len/diag':>10}{'seconds':>9}")
    records = []
    for name, V, F in cases(Path(args.meshes)):
        lo, hi = V.min(axis=0), V.max(axis=0)
        X = (V - (lo + hi) / 2) / np.linalg.norm(hi - lo)
        e, r = energy("cov", X, F)[0], ruling_directions(X, F)
        best = np.inf
        for _ in range(max(1, args.repeat)):
            t0 = time.perf_counter()
            m = cut_metrics(cut_developed(V, F, e, r, settings))
            best = min(best, time.perf_counter() - t0)
        print(f"{name:<20}{len(F):>8d}{int(genus(F).sum()):>6d}{len(boundary_loops(F)):>6d}{int(m['seam_vertices']):>7d}"
              f"{int(m['cut_edges']):>10d}{m['cut_length_over_diag']:>10.2f}{best:>9.3f}", flush=True)
        records.append({"case": name, "faces": len(F), "genus": int(genus(F).sum()),
                        "boundary_loops": len(boundary_loops(F)), "seam_vertices": int(m["seam_vertices"]),
                        "cut_edges": int(m["cut_edges"]), "cut_length_over_diag": float(m["cut_length_over_diag"]),
                        "seconds": round(best, 4)})
    if len(records) == 5:                                     # every mesh was found
        write_record("cut", records, epsilon=args.epsilon, repeat=args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
