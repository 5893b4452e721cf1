"""The whole pipeline as a user runs it, and the headline numbers of every stage.

Cases: the bundled example (spot) with the default config, and the bunny with
``configs/approximate.yaml`` — each a real ``devfab run --force`` into a temporary output folder,
the numbers read from its manifest. Writes ``benchmarks/records/pipeline.json`` (the README's
"Measured" table and the bundled-example tests' reference values come from it) and prints one block
per case.

    python benchmarks/bench_pipeline.py [--only spot]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402

CASES = {
    "spot": (None, None),                                                       # the README's main job
    "bunny": (ROOT / "configs" / "approximate.yaml", ROOT / "tests" / "data" / "bunny.obj"),
}
#: stage -> the metrics worth a line in the README and a check in the tests
HEADLINE = {
    "coarsen": ("faces", "min_angle_deg", "hausdorff_over_diag"),
    "develop": ("faces", "daf", "flow_daf", "presnap_daf", "flat_hinge_fraction", "hinge_daf", "hausdorff_over_diag",
                "min_angle_deg", "inverted_faces", "folded_edges", "seam_curve_fraction", "isolated_fraction"),
    "cut": ("cut_edges", "cut_length_over_diag", "components"),
    "flatten": ("pieces", "stretch_max", "overlap_area_fraction", "unresolved_pieces", "stretch_over_limit_pieces",
                "pieces_joined", "shattered_faces", "outline_turn_mean_deg", "outline_turn_over_30_share"),
    "strips": ("patches", "traced_patches", "strip_area_share", "strip_union_share", "developable_area_covered"),
    "milling": ("surfaces", "step_faces", "step_shells", "twist_mean_deg", "twist_max_deg", "deviation_max_mm",
                "deviation_mean_mm", "overcut_max_mm", "global_gouge_positions", "tool_positions", "millable_share",
                "step_area_share", "step_union_share"),
    "sheets": ("sheets", "pieces", "tabs", "utilisation", "cut_length_mm", "score_length_mm", "score_over_cut"),
}


def run_case(name: str, config: Path | None, mesh: Path | None, out: Path) -> dict:
    cmd = [sys.executable, "-m", "pipeline.cli", "run", "--out", str(out), "--quiet", "--force"]
    cmd += [str(config)] if config else []
    cmd += ["--input", str(mesh)] if mesh else []
    t = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    manifest = json.loads(next(out.glob("*/manifest.json")).read_text())
    case = {"case": name, "config": config.name if config else "default", "wall_seconds": round(wall, 2)}
    for stage, keys in HEADLINE.items():
        rec = manifest["stages"].get(stage)
        if rec is None:
            continue
        case[stage] = {k: rec["metrics"][k] for k in keys if k in rec["metrics"]}
        case[stage]["seconds"] = round(rec["compute_seconds"], 2)
    return case


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=sorted(CASES), nargs="+")
    args = ap.parse_args(argv)
    cases = []
    for name in args.only or CASES:
        config, mesh = CASES[name]
        with tempfile.TemporaryDirectory(prefix=f"devfab-bench-{name}-") as tmp:
            case = run_case(name, config, mesh, Path(tmp))
        cases.append(case)
        print(f"{name}: wall {case['wall_seconds']} s")
        for stage in HEADLINE:
            if stage in case:
                print(f"  {stage:8s} " + "  ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                    for k, v in case[stage].items()))
    if args.only is None:
        write_record("pipeline", cases)


if __name__ == "__main__":
    main()
