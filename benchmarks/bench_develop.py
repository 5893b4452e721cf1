"""Whole-stage benchmark of the develop stage: the shipped configs on the test meshes (tests/data).

Cases: ``configs/approximate.yaml`` on ``spot.obj`` and ``bunny.obj`` (coarsened to ~1.5k faces,
flowed, 4-1 subdivided to ~6k, flowed, finished), ``bunny-24k`` (the same on the
bunny coarsened to 6k, so the flow runs at ~24k faces: how the stage scales; the shipped schedule
only) and ``configs/design.yaml`` (the 99-face vase cage through three subdivisions), each with the
finishes and round types compared (``VARIANTS``): the shipped schedule (the paper's flow, the hinge
finish with flat seams and released cones), the hinge finish without those and with a snap of the
nearly flat vertices after it (as first shipped), the schedule shipped before the hinge finish (a longer
flow, a polish round and a snap of every vertex off the seams), Gauss image thinning alone (in place
of the flow's rounds), and the paper's flow followed by a thinning round (the design cage's snap
variant is its schedule before the hinge finish, with a polish round and a 3 % band). Each case is a real ``devfab
run --force`` in a temporary output folder; the figures come from its manifest. Prints the load average, then two
lines per case: develop-stage wall seconds, faces in/out, DAF after the pure flow / before the snap
/ final, symmetric Hausdorff and mean distance to the stage input (% of the bounding-box diagonal),
minimum corner angle, inverted / opposed faces and folded edges, optimiser steps and
energy+gradient evaluations; then where the curvature sits (curved vertices |K| ≥ 1e-3: % on seam
curves (≥ 2 curved neighbours), % isolated cones, % of |K| on isolated vertices, connected curved
components), the share of flat vertices that are hinges, and the cov energy at start / after the
pure flow / end. Time per energy+gradient evaluation is benchmarks/bench_energies.py; what the
numbers decided: docs/decisions.md, Develop. A full run (no ``--only``) writes
``benchmarks/records/develop.json``: one case per mesh with every figure printed.

    python benchmarks/bench_develop.py [--meshes DIR] [--only spot,bunny,bunny-24k,design]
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
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402

MESHES = ROOT / "tests" / "data"
#: the develop-stage metrics the benchmark prints, in the record under the same names
METRICS = ("faces_in", "faces", "daf", "hinge_daf", "flow_daf", "flow_hinge_daf", "presnap_daf", "presnap_hinge_daf",
           "hausdorff_over_diag", "mean_distance_over_diag",
           "min_angle_deg", "inverted_faces", "opposed_faces", "folded_edges", "steps", "evaluations",
           "curved_vertices", "seam_curve_fraction", "isolated_fraction", "isolated_K_fraction", "curved_components",
           "flat_hinge_fraction", "start_cov", "flow_cov", "end_cov")


def cases(meshes: Path):
    """(name, config, mesh, extra --set overrides, variants run or None for all)."""
    return [
        ("spot", ROOT / "configs" / "approximate.yaml", meshes / "spot.obj", [], None),
        ("bunny", ROOT / "configs" / "approximate.yaml", meshes / "bunny.obj", [], None),
        # the size scaling case: coarsened to 6k instead of 1.5k, so the flow runs at ~24k faces
        # after the subdivision; the shipped schedule only (a run takes about a minute)
        ("bunny-24k", ROOT / "configs" / "approximate.yaml", meshes / "bunny.obj", ["coarsen.target_faces=6000"],
         ("hinge",)),
        ("design", ROOT / "configs" / "design.yaml", None, [], None),
    ]


_COV = "{energy: cov, optimizer: lbfgs, max_iterations: %d%s}"
_THIN = "{method: thinning, max_iterations: %d%s}"
_SUB = ", subdivide_before: true"
_POLISH = ("{energy: cov, optimizer: lbfgs, max_iterations: 100, defect_weight: 10, defect_cutoff: 1.0, "
           "defect_smoothing: 1.0e-4, seam_energy: 0.007, seam_defect: 0.03}")
#: the snap's settings as the configs shipped them until 2026-12-24 (now off there)
_OLD_SNAP = ["develop.snap_iterations=40", "develop.snap_max_move=0.01"]
#: the hinge finish as first shipped: no released cones, no flat seams, a snap after it
_PLAIN = ["develop.hinge_release_iterations=0", "develop.hinge_flat_seam_cutoff=0", "develop.snap_cutoff=0.003",
          *_OLD_SNAP]
#: variant -> --set overrides of the develop section on the approximate config's schedule (which is
#: the hinge variant); snap: the schedule shipped before the hinge finish (a longer fine round, a seam-aware
#: polish round, then the snap of every non-seam vertex); hinge-plain: the hinge finish without
#: released cones and flat seams, then the snap of the nearly flat vertices (the hinge finish as
#: first shipped). Every variant keeps the config's fidelity band.
VARIANTS = {
    "snap": ["develop.finish=snap", "develop.snap_cutoff=1.0", *_OLD_SNAP,
             f"develop.rounds=[{_COV % (300, '')}, {_COV % (400, _SUB)}, {_POLISH}]"],
    "hinge": [],
    "hinge-plain": _PLAIN,
    "thinning": ["develop.finish=snap", "develop.snap_cutoff=0.003", *_OLD_SNAP,
                 f"develop.rounds=[{_THIN % (100, '')}, {_THIN % (150, _SUB)}]"],
    "flow+thinning": ["develop.finish=snap", "develop.snap_cutoff=0.003", *_OLD_SNAP,
                      f"develop.rounds=[{_COV % (300, '')}, {_COV % (200, _SUB)}, {_THIN % (150, '')}]"],
}
#: the design cage keeps its own rounds (three subdivisions); snap: its schedule before the hinge
#: finish (a polish round, the snap of every vertex off the seams, a 3 % band); thinning
#: replaces its covariance rounds, flow+thinning adds a thinning round after them
_DESIGN_ROUNDS = ("{energy: comb, optimizer: lbfgs, max_iterations: 60}, "
                  + ", ".join([_COV % (100, _SUB)] * 3))
_DESIGN_POLISH = ("{energy: cov, optimizer: lbfgs, max_iterations: 40, defect_weight: 10, defect_cutoff: 1.0, "
                  "defect_smoothing: 1.0e-4, seam_energy: 0.007, seam_defect: 0.03}")
DESIGN_VARIANTS = {
    "snap": [f"develop.rounds=[{_DESIGN_ROUNDS}, {_DESIGN_POLISH}]", "develop.finish=snap",
             "develop.snap_cutoff=1.0", "develop.fidelity_tolerance=0.03", *_OLD_SNAP],
    "hinge": [],
    "hinge-plain": _PLAIN,
    "thinning": [f"develop.rounds.{i}.method=thinning" for i in range(4)],
    "flow+thinning": [f"develop.rounds=[{_DESIGN_ROUNDS}, {_THIN % (40, '')}]"],
}


def run_case(config: Path, mesh: Path | None, out: Path, overrides=()) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "pipeline.cli", "run", str(config), "--out", str(out), "--until", "develop",
           "--quiet", "--force"]
    for o in overrides:
        cmd += ["--set", o]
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
    ap.add_argument("--only", default=",".join(c[0] for c in cases(MESHES)))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    args = ap.parse_args()
    wanted = set(args.only.split(","))
    variants = args.variants.split(",")
    records = []
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {os.cpu_count()} cores")
    for (name, config, mesh, extra, only), variant in ((c, v) for c in cases(args.meshes) for v in variants):
        if name not in wanted or (only is not None and variant not in only):
            continue
        with tempfile.TemporaryDirectory() as tmp:
            table = DESIGN_VARIANTS if config.name == "design.yaml" else VARIANTS
            manifest, total = run_case(config, mesh, Path(tmp), extra + table[variant])
        st = manifest["stages"]["develop"]
        m = st["metrics"]
        print(f"{name:9s} {variant:14s} develop {st['seconds']:6.1f} s (run {total:5.1f} s)  "
              f"faces {int(m['faces_in'])}->{int(m['faces'])}  DAF {m['daf']:.3f}  "
              f"hinge-DAF {m.get('hinge_daf', float('nan')):.3f}  "
              f"Hausdorff {100 * m['hausdorff_over_diag']:.2f} %  mean {100 * m['mean_distance_over_diag']:.2f} %  "
              f"min angle {m['min_angle_deg']:.2f}°  inverted {int(m['inverted_faces'])}  "
              f"opposed {int(m['opposed_faces'])}  folded {int(m['folded_edges'])}  "
              f"steps {int(m['steps'])}  evals {int(m['evaluations'])}", flush=True)
        if "seam_curve_fraction" in m:
            print(f"{'':9s} DAF flow {m.get('flow_daf', float('nan')):.3f} / pre-snap {m.get('presnap_daf', float('nan')):.3f} "
                  f"/ final {m['daf']:.3f}  curved {int(m['curved_vertices'])}: on curves "
                  f"{100 * m['seam_curve_fraction']:.0f} %, isolated {100 * m['isolated_fraction']:.1f} % "
                  f"(|K| share {100 * m['isolated_K_fraction']:.1f} %), components {int(m['curved_components'])}  "
                  f"flat hinges {100 * m['flat_hinge_fraction']:.0f} %  cov {m['start_cov']:.1f} -> "
                  f"{m.get('flow_cov', float('nan')):.1f} (flow) -> {m['end_cov']:.1f}", flush=True)
        records.append({"case": name, "variant": variant, "config": config.name,
                        "develop_seconds": round(st["seconds"], 2),
                        "run_seconds": round(total, 2), **{k: m[k] for k in METRICS if k in m}})
    if wanted >= {c[0] for c in cases(args.meshes)} and set(variants) == set(VARIANTS):
        write_record("develop", records)


if __name__ == "__main__":
    main()
