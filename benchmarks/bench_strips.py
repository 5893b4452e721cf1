"""Benchmark of the strips and milling stages: whole-stage time and time per patch.

Prints one line per case: faces, rulings, strips, patches, share of the area in strips, strips-stage
seconds, milling-stage seconds (surfaces + sewing + STEP/IGES + read-back + toolpath + gouge checks),
milling seconds per patch, max deviation (mm), max twist of the unfolded patches (°), STEP valid, and the
STEP file read back (faces, shells, faces per shell, area over the mesh area, twist and deviation
sampled on its faces), the tool positions colliding with the model (remote: another part of it), the
deepest entry of the model into a cut position and the collision-free share of the surfaces.

Cases: the test meshes (bundled spot, and bunny / cone / hemisphere from tests/data) and a box (2 × 1 ×
0.6, 768 faces: developable but for its corners) each run through coarsen + develop with the default
config first (not timed; cached under --out), then exactly
developable synthetic meshes (cylinder with 1000 rulings, irregularly triangulated cylinder and cone
without a ruling along the edges, a cylinder+cone pair, a tangent developable, a folded sheet) at tens
of thousands of faces, and the irregular cone, tangent developable and wave cylinder of the tests
(3.6-4.9 k faces).  A full run (no ``--skip-real``, every test mesh found) writes
``benchmarks/records/strips.json``: one case per line with every figure printed.

    python benchmarks/bench_strips.py [--meshes DIR] [--out DIR] [--repeat 3] [--skip-real] [--method field]

``--method`` runs every case with that strips method (printed only, no record).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.artifacts import MeshArtifact, load_artifact  # noqa: E402
from pipeline.engine import StageContext  # noqa: E402
from stages import milling, strips  # noqa: E402


MILLING_FIGURES = ("step_faces", "step_shells", "step_faces_per_shell_mean", "step_free_edges", "step_area_share",
                   "step_twist_mean_deg", "step_twist_max_deg", "step_deviation_max_mm", "tool_positions",
                   "collision_positions", "collision_positions_own", "collision_positions_near",
                   "collision_positions_remote", "cut_positions", "cut_penetration_max_mm", "millable_share",
                   "link_moves_colliding")


def _ruled_meshes():
    spec = importlib.util.spec_from_file_location("ruled_meshes", ROOT / "tests" / "ruled_meshes.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def developed(input_path: Path | None, out: Path) -> MeshArtifact:
    from pipeline.config import load_run_config
    from pipeline.engine import Runner, discover_stages

    registry = discover_stages()
    cfg = load_run_config(None, {k: s.config_model for k, s in registry.items()},
                          input_override=None if input_path is None else str(input_path))
    Runner(cfg, out, registry=registry, quiet=True).run(until="develop")
    return load_artifact(out / cfg.name / "develop" / "artifact")


def _box_obj(out: Path) -> Path:
    """A 2 × 1 × 0.6 box, its faces split three times (768 faces), written to ``out/box.obj``."""
    import trimesh

    box = trimesh.creation.box(extents=(2.0, 1.0, 0.6))
    V, F = box.vertices, box.faces
    for _ in range(3):
        V, F = trimesh.remesh.subdivide(V, F)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "box.obj"
    trimesh.Trimesh(V, F, process=False).export(path)
    return path


def cases(args):
    rm = _ruled_meshes()
    exact = strips.Config(dihedral_tol_deg=1e-3)
    if not args.skip_real:
        out = Path(args.out)
        yield "spot (developed)", developed(None, out / "spot"), strips.Config()
        for name in ("bunny", "cone", "hemisphere"):
            p = Path(args.meshes) / f"{name}.obj"
            if p.exists():
                yield f"{name} (developed)", developed(p, out / name), strips.Config()
        yield "box (developed)", developed(_box_obj(out), out / "box"), strips.Config()
    yield "cylinder 1000 rulings", MeshArtifact(*rm.cylinder(k=1000, rows=12)), exact
    # irregular triangulations (no ruling is a mesh edge): field patches and traced rulings, default config
    yield "irregular cylinder 200x80", MeshArtifact(*rm.random_cylinder(200, 80)), strips.Config()
    yield "irregular cone 200x80", MeshArtifact(*rm.random_cone(200, 80)), strips.Config()
    yield "irregular cone 80x32", MeshArtifact(*rm.random_cone(80, 32)), strips.Config()
    yield "irregular tangent developable 80x24", MeshArtifact(*rm.random_developable("tangent")), strips.Config()
    yield "irregular wave cylinder 80x24", MeshArtifact(*rm.random_developable("wave")), strips.Config()
    yield "cylinder+cone 2x400", MeshArtifact(*rm.cylinder_cone(k=400, rows=10)), exact
    yield "tangent developable 800", MeshArtifact(*rm.tangent_developable(k=800, rows=12)), exact
    yield "folded sheet 40 folds", MeshArtifact(*rm.folded_sheet(rows=20, cols_per_panel=10,
                                                                folds=tuple(0.3 * (-1) ** i for i in range(40)))), exact


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", default=str(ROOT / "tests" / "data"))
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "devfab_bench_strips"))
    ap.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    ap.add_argument("--skip-real", action="store_true", help="only the synthetic developables")
    ap.add_argument("--method", choices=["auto", "edges", "traced", "field"], default=None,
                    help="strips method for every case (default: each case's own config; the record is "
                    "written only then)")
    args = ap.parse_args(argv)
    records = []
    for name, dev, scfg in cases(args):
        if args.method is not None:
            scfg = scfg.model_copy(update={"method": args.method})
        best_s = best_m = np.inf
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                t0 = time.perf_counter()
                s = strips.run({"develop": dev}, scfg, StageContext(workdir=Path(tmp)))
                t1 = time.perf_counter()
                m = milling.run({"strips": s}, milling.Config(), StageContext(workdir=Path(tmp)))
                t2 = time.perf_counter()
            best_s, best_m = min(best_s, t1 - t0), min(best_m, t2 - t1)
        sm, mm = s.metrics, m.metrics
        per_patch = best_m / max(mm["patches"], 1)
        print(f"{name:26s} faces {len(dev.F):7d}  rulings {int(sm['rulings']):5d}  strips {int(sm['strips']):5d}  "
              f"patches {int(sm['patches']):4d} ({int(sm.get('traced_patches', 0))} traced)  "
              f"strip area {100 * sm['strip_area_share']:5.1f} %  "
              f"strips {best_s:6.3f} s  milling {best_m:6.3f} s ({1000 * per_patch:7.2f} ms/patch)  "
              f"dev {mm['deviation_max_mm']:.3g} mm  twist {mm['twist_max_unfolded_deg']:.3g}° "
              f"(mean {mm['twist_mean_deg']:.2g}°)  overcut {mm['overcut_max_mm']:.2g} mm  "
              f"STEP valid {bool(mm['step_valid'])}  STEP {int(mm['step_faces'])} faces / {int(mm['step_shells'])} "
              f"shells ({mm['step_faces_per_shell_mean']:.2g} per shell), {100 * mm['step_area_share']:.1f} % of area, "
              f"twist {mm['step_twist_mean_deg']:.2g}° / {mm['step_twist_max_deg']:.2g}°, "
              f"dev {mm['step_deviation_max_mm']:.3g} mm  collisions {int(mm['collision_positions'])} of "
              f"{int(mm['tool_positions'])} (remote {int(mm['collision_positions_remote'])}), cut pen max "
              f"{mm['cut_penetration_max_mm']:.3g} mm, collision-free {100 * mm['millable_share']:.1f} %", flush=True)
        records.append({"case": name, "faces": len(dev.F), "rulings": int(sm["rulings"]), "strips": int(sm["strips"]),
                        "patches": int(sm["patches"]), "traced_patches": int(sm.get("traced_patches", 0)),
                        "strip_area_share": float(sm["strip_area_share"]), "strips_seconds": round(best_s, 4),
                        "milling_seconds": round(best_m, 4), "milling_ms_per_patch": round(1000 * per_patch, 3),
                        "deviation_max_mm": float(mm["deviation_max_mm"]),
                        "twist_max_unfolded_deg": float(mm["twist_max_unfolded_deg"]),
                        "twist_mean_deg": float(mm["twist_mean_deg"]), "overcut_max_mm": float(mm["overcut_max_mm"]),
                        "step_valid": bool(mm["step_valid"]),
                        **{k: float(mm[k]) for k in MILLING_FIGURES}})
    # every case ran (no test mesh missing), each with its own strips config
    every_mesh = all((Path(args.meshes) / f"{name}.obj").exists() for name in ("bunny", "cone", "hemisphere"))
    if not args.skip_real and every_mesh and args.method is None:
        write_record("strips", records, repeat=args.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
