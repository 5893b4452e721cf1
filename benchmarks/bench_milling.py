"""Benchmark of the milling stage's outputs, measured from the files it writes: sewing, coverage and
collisions, before and after a code change.

Each case is a run folder of the pipeline (``devfab run`` through milling): the bundled spot with the
default config, and bunny from tests/data with the default config.  This script runs the worktree's
pipeline on both (cached under ``--out``; the strips / milling seconds come from its manifest, one run
each, and the strips and milling stages are timed again in-process, best of ``--repeat``: on a shared
machine one run can be half as slow again) and, with ``--before ROOT``, measures
the run folders ``ROOT/spot/default`` and ``ROOT/bunny/default`` made by another version of the code
(e.g. ``devfab run`` of the main checkout) the same way.  Every figure is measured here, not read
from the stage's own metrics:

* the STEP file read back with OCC: faces, shells, faces per shell, free edges, validity, the area of
  its faces over the developed mesh's area, twist and deviation sampled on the B-spline faces it holds;
* the tool positions (artifact ``cl_tip_mm`` / ``cl_axis``; the cutter length is the ruling's length on
  the stored surface plus two extensions) against the whole developed mesh with the exact cutter test
  (:func:`pipeline.fabrication.collision.cutter_penetration`): how many collide (the model enters the
  cutter by more than 0.01 mm), and how many of the positions the CL file cuts do, and how deep;
* whether the strips artifact of the two runs is the same (arrays equal).

    python benchmarks/bench_milling.py [--before ROOT] [--out DIR] [--repeat 3]

Writes ``benchmarks/records/milling.json`` (both cases, before and after when ``--before`` is given).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.artifacts import load_artifact  # noqa: E402

CASES = {"spot": None, "bunny": ROOT / "tests" / "data" / "bunny.obj"}
TOL_MM = 0.01
MOVE_SAMPLES = 31   # interior points checked on each move between two cut positions (the stage checks 15)


def run_pipeline(name: str, mesh: Path | None, out: Path) -> Path:
    """The worktree's pipeline through milling on ``mesh`` (None: the bundled example), default config;
    returns the run folder."""
    from pipeline.config import load_run_config
    from pipeline.engine import Runner, discover_stages

    registry = discover_stages()
    cfg = load_run_config(None, {k: s.config_model for k, s in registry.items()},
                          input_override=None if mesh is None else str(mesh))
    Runner(cfg, out / name, registry=registry, quiet=True).run(until="milling")
    return out / name / cfg.name


def cut_rows_of_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(patch, u, tip, axis)`` of the positions a CL CSV cuts: every row of the old format (one row
    per tool position, header ``patch,ruling,u,...``), the ``cut`` rows of the new one (``move,...``)."""
    rows = [line.split(",") for line in path.read_text().splitlines() if not line.startswith("#")]
    head, body = rows[0], rows[1:]
    if head[0] == "move":
        body = [r[1:] for r in body if r[0] == "cut"]
    d = np.array([[float(x) for x in r[:9]] for r in body]).reshape(-1, 9)
    return d[:, 0].astype(np.int64), d[:, 2], d[:, 3:6], d[:, 6:9]


def cutter_lengths(arrays, ext: float) -> np.ndarray:
    """Per tool position of a milling artifact: the ruling's length on its stored surface at ``cl_u``
    plus two extensions (the cutter segment in the cut).  Positions come patch after patch in the
    order of the surfaces (``surface_patch`` when stored, else the order the patches first appear)."""
    from pipeline.fabrication.ruled_surface import surfaces_from_arrays

    patch, u = np.asarray(arrays["cl_patch"]), np.asarray(arrays["cl_u"])
    order = (np.asarray(arrays["surface_patch"]) if "surface_patch" in arrays
             else patch[np.sort(np.unique(patch, return_index=True)[1])])
    out = np.zeros(len(u))
    for surf, p in zip(surfaces_from_arrays(arrays), order.tolist()):
        sel = patch == p
        A, B = surf.evaluate(u[sel], 0.0), surf.evaluate(u[sel], 1.0)
        out[sel] = np.linalg.norm(B - A, axis=1) + 2 * ext
    return out


def measure_run(run_dir: Path) -> dict:
    """Every figure of the module docstring for one run folder."""
    from pipeline.fabrication.collision import TriangleSpheres, cutter_penetration
    from pipeline.fabrication.occ_export import read_step, ruled_bspline_faces, step_report
    from pipeline.fabrication.ruled_surface import surface_twist_and_deviation
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.core.quantities import face_areas

    manifest = json.loads((run_dir / "manifest.json").read_text())
    st = manifest["stages"]
    mcfg = manifest["config"]["milling"]
    art = load_artifact(run_dir / "milling" / "artifact")
    a, m = art.arrays, art.metrics
    scale = float(m["mm_per_unit"])
    Vmm, F = np.asarray(art.V) * scale, np.asarray(art.F)
    mesh_area = float(face_areas(Vmm, F).sum())
    shape = read_step(run_dir / "milling" / "files" / "surfaces.step")
    rep = step_report(shape)
    q = surface_twist_and_deviation(ruled_bspline_faces(shape), MeshDistance(Vmm, F))
    per_shell = rep["faces_per_shell"]
    # every tool position and the positions the CL file cuts, against the whole model
    r, ext = float(mcfg["tool_radius_mm"]), float(mcfg["extension_mm"])
    L = cutter_lengths(a, ext)
    spheres = TriangleSpheres(Vmm, F)
    depth = cutter_penetration(a["cl_tip_mm"], a["cl_axis"], L, r, spheres).depth
    patch, u, tip, axis = cut_rows_of_csv(run_dir / "milling" / "files" / "toolpath.csv")
    key = {(int(p), round(float(x), 9)): i for i, (p, x) in enumerate(zip(a["cl_patch"], a["cl_u"]))}
    idx = np.array([key[(int(p), round(float(x), 9))] for p, x in zip(patch, u)], np.int64)
    cut_depth = cutter_penetration(tip, axis, L[idx], r, spheres).depth
    # the moves between consecutive cut positions of a patch, as a machine interpolates them
    k = np.flatnonzero((patch[1:] == patch[:-1]) & (idx[1:] == idx[:-1] + 1))
    s = (np.arange(1, MOVE_SAMPLES + 1) / (MOVE_SAMPLES + 1))[None, :, None]
    mt = (1 - s) * tip[k][:, None] + s * tip[k + 1][:, None]
    ma = (1 - s) * axis[k][:, None] + s * axis[k + 1][:, None]
    ma /= np.linalg.norm(ma, axis=2, keepdims=True)
    ml = (1 - s[..., 0]) * L[idx[k]][:, None] + s[..., 0] * L[idx[k + 1]][:, None]
    move_depth = cutter_penetration(mt.reshape(-1, 3), ma.reshape(-1, 3), ml.ravel(), r, spheres).depth
    move_depth = move_depth.reshape(len(k), MOVE_SAMPLES).max(axis=1, initial=0.0)
    return {
        "strips_seconds": st["strips"]["compute_seconds"], "milling_seconds": st["milling"]["compute_seconds"],
        "strip_area_share": load_artifact(run_dir / "strips" / "artifact").metrics["strip_area_share"],
        "step_valid": bool(rep["valid"]), "step_faces": rep["faces"], "step_shells": rep["shells"],
        "step_faces_per_shell_mean": float(np.mean(per_shell)), "step_faces_per_shell_max": int(max(per_shell)),
        "step_free_edges": rep["free_edges"], "step_area_share": rep["area"] / mesh_area,
        "step_twist_mean_deg": q["twist_mean"], "step_twist_max_deg": q["twist_max"],
        "step_deviation_max_mm": q["deviation_max"],
        "tool_positions": len(depth), "colliding_positions": int((depth > TOL_MM).sum()),
        "cut_positions": len(idx), "cut_positions_colliding": int((cut_depth > TOL_MM).sum()),
        "cut_penetration_max_mm": float(cut_depth.max(initial=0.0)),
        "cut_moves": len(k), "cut_moves_colliding": int((move_depth > TOL_MM).sum()),
        "cut_move_penetration_max_mm": float(move_depth.max(initial=0.0)),
        # the stage's own figures (None where the code did not have them)
        **{f"stage_{k}": m.get(k) for k in ("millable_share", "millable_share_unlifted", "lifted_positions",
                                            "dropped_positions", "lift_max_mm", "lift_mean_mm", "cut_runs",
                                            "link_moves_colliding", "cut_spans_refused", "patch_groups",
                                            "shared_rails", "shared_rulings")},
    }


def same_strips(a: Path, b: Path) -> bool:
    """The strips artifacts of two run folders hold equal arrays, fields and metrics."""
    return load_artifact(a / "strips" / "artifact").equals(load_artifact(b / "strips" / "artifact"))


def stage_seconds(run_dir: Path, name: str, source: str, repeat: int) -> float:
    """Best of ``repeat`` in-process runs of the stage ``name`` (``strips`` or ``milling``) on the run's
    ``source`` artifact (``develop`` or ``strips``), with the run's config."""
    import importlib

    from pipeline.engine import StageContext

    stage = importlib.import_module(f"stages.{name}")
    art = load_artifact(run_dir / source / "artifact")
    cfg = stage.Config(**json.loads((run_dir / "manifest.json").read_text())["config"][name])
    best = np.inf
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            stage.run({source: art}, cfg, StageContext(workdir=Path(tmp)))
            best = min(best, time.perf_counter() - t0)
    return best


def line(name: str, code: str, f: dict) -> str:
    return (f"{name:6s} {code:6s} STEP {f['step_faces']} faces / {f['step_shells']} shells "
            f"({f['step_faces_per_shell_mean']:.2f} per shell, max {f['step_faces_per_shell_max']}), free edges "
            f"{f['step_free_edges']}, valid {f['step_valid']}, area {100 * f['step_area_share']:.1f} % "
            f"(strips {100 * f['strip_area_share']:.1f} %), twist {f['step_twist_mean_deg']:.2f}° / "
            f"{f['step_twist_max_deg']:.3g}°, dev {f['step_deviation_max_mm']:.3g} mm | positions "
            f"{f['tool_positions']}, colliding {f['colliding_positions']}, cut {f['cut_positions']} of which "
            f"colliding {f['cut_positions_colliding']} (deepest {f['cut_penetration_max_mm']:.3g} mm), moves between "
            f"them {f['cut_moves']} of which colliding {f['cut_moves_colliding']} (deepest "
            f"{f['cut_move_penetration_max_mm']:.3g} mm), lifted "
            f"{f['stage_lifted_positions']} (max {f['stage_lift_max_mm']}), collision-free share "
            f"{f['stage_millable_share']} | "
            f"strips {f['strips_seconds']:.2f} s, milling {f['milling_seconds']:.2f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default=None, help="output root of the other code's runs (ROOT/<case>/default)")
    ap.add_argument("--out", default=str(Path(tempfile.gettempdir()) / "devfab_bench_milling"))
    ap.add_argument("--repeat", type=int, default=3, help="in-process strips and milling timing: best of this many runs")
    args = ap.parse_args(argv)
    records = []
    for name, mesh in CASES.items():
        after_dir = run_pipeline(name, mesh, Path(args.out))
        after = measure_run(after_dir)
        after["strips_stage_best_seconds"] = round(stage_seconds(after_dir, "strips", "develop", args.repeat), 3)
        after["milling_stage_best_seconds"] = round(stage_seconds(after_dir, "milling", "strips", args.repeat), 3)
        print(line(name, "after", after), f"(in-process best: strips {after['strips_stage_best_seconds']:.2f} s, "
              f"milling {after['milling_stage_best_seconds']:.2f} s)", flush=True)
        rec = {"case": name, "config": "default", "after": after}
        if args.before:
            before_dir = Path(args.before) / name / "default"
            before = measure_run(before_dir)
            print(line(name, "before", before), flush=True)
            rec["before"] = before
            rec["strips_unchanged"] = same_strips(before_dir, after_dir)
            print(f"{name:6s} strips artifact unchanged: {rec['strips_unchanged']}", flush=True)
        records.append(rec)
    write_record("milling", records, repeat=args.repeat, tolerance_mm=TOL_MM,
                 before=("run folders of " + args.before) if args.before else None)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
