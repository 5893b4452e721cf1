"""Wall time of a sweep with 1 vs 2 Dask workers, and what sharing upstream stages saves.

Each case starts from an empty cache. "from scratch" is the compute time one-by-one runs of every
variant on an empty cache would need (sum over variants of all their stages); "unique" is what the
sweep has to compute (each distinct stage key once). Also times one cached rerun.
Usage: python benchmarks/bench_sweep.py [SWEEP.yaml] [--workers 1 2] [--out DIR]
(default sweep: configs/sweeps/epsilon.yaml, 4 variants of the bundled example)
With the default sweep and both 1 and 2 workers it writes ``benchmarks/records/sweep.json``: one case
per worker count (every figure printed, and the speed-up over 1 worker).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402
from pipeline.sweep import load_sweep, run_sweep  # noqa: E402
from pipeline.reports.sweep import reuse_totals  # noqa: E402

DEFAULT_SWEEP = ROOT / "configs" / "sweeps" / "epsilon.yaml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sweep", nargs="?", default=str(DEFAULT_SWEEP))
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    spec = load_sweep(args.sweep)
    base = Path(args.out or tempfile.mkdtemp(prefix="devfab-bench-sweep-"))
    walls, records = {}, []
    for n in args.workers:
        out = base / f"workers-{n}"
        t0 = time.perf_counter()
        outcome = run_sweep(spec, out, workers=n, quiet=True, reports=False)
        walls[n] = time.perf_counter() - t0
        t = reuse_totals(outcome)
        print(f"{n} worker(s): wall {walls[n]:7.1f} s | variants ok {t['variants_ok']}/{t['variants']} | "
              f"tasks {t['tasks']} ({t['tasks_ran']} ran) | compute from scratch {t['compute_seconds_from_scratch']:.1f} s, "
              f"unique {t['compute_seconds_unique']:.1f} s, saved by reuse {t['compute_seconds_saved_by_reuse']:.1f} s",
              flush=True)
        t0 = time.perf_counter()
        run_sweep(spec, out, workers=n, quiet=True, reports=False)
        rerun = time.perf_counter() - t0
        print(f"{n} worker(s): cached rerun wall {rerun:.1f} s (cluster start-up included)", flush=True)
        records.append({"case": f"{n} worker(s)", "workers": n, "wall_seconds": round(walls[n], 2),
                        "variants": t["variants"], "variants_ok": t["variants_ok"], "tasks": t["tasks"],
                        "tasks_ran": t["tasks_ran"], "compute_seconds_from_scratch": t["compute_seconds_from_scratch"],
                        "compute_seconds_unique": t["compute_seconds_unique"],
                        "compute_seconds_saved_by_reuse": t["compute_seconds_saved_by_reuse"],
                        "cached_rerun_wall_seconds": round(rerun, 2)})
    if 1 in walls and len(walls) > 1:
        for n, w in walls.items():
            if n != 1:
                print(f"speed-up {n} vs 1 worker(s): {walls[1] / w:.2f}x")
        for rec in records:
            rec["speedup_over_1_worker"] = round(walls[1] / walls[rec["workers"]], 3)
    if Path(args.sweep).resolve() == DEFAULT_SWEEP.resolve() and {1, 2} <= set(walls):
        write_record("sweep", records, sweep=spec.name)


if __name__ == "__main__":
    main()
