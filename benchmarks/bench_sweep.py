"""Wall time of a sweep with 1 vs 2 Dask workers, and what sharing upstream stages saves.

Each case starts from an empty cache. "from scratch" is the compute time one-by-one runs of every
variant on an empty cache would need (sum over variants of all their stages); "unique" is what the
sweep has to compute (each distinct stage key once). Also times one cached rerun.
Usage: python benchmarks/bench_sweep.py [SWEEP.yaml] [--workers 1 2] [--out DIR]
(default sweep: configs/sweeps/epsilon.yaml, 4 variants of the bundled example)
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pipeline.sweep import load_sweep, run_sweep
from pipeline.reports.sweep import reuse_totals

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("sweep", nargs="?", default=str(ROOT / "configs" / "sweeps" / "epsilon.yaml"))
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    spec = load_sweep(args.sweep)
    base = Path(args.out or tempfile.mkdtemp(prefix="devfab-bench-sweep-"))
    walls = {}
    for n in args.workers:
        out = base / f"workers-{n}"
        t0 = time.perf_counter()
        outcome = run_sweep(spec, out, workers=n, quiet=True, reports=False)
        walls[n] = time.perf_counter() - t0
        t = reuse_totals(outcome)
        print(f"{n} worker(s): wall {walls[n]:7.1f} s | variants ok {t['variants_ok']}/{t['variants']} | "
              f"tasks {t['tasks']} ({t['tasks_ran']} ran) | compute from scratch {t['compute_seconds_from_scratch']:.1f} s, "
              f"unique {t['compute_seconds_unique']:.1f} s, saved by reuse {t['compute_seconds_saved_by_reuse']:.1f} s")
        t0 = time.perf_counter()
        run_sweep(spec, out, workers=n, quiet=True, reports=False)
        print(f"{n} worker(s): cached rerun wall {time.perf_counter() - t0:.1f} s (cluster start-up included)")
    if 1 in walls and len(walls) > 1:
        for n, w in walls.items():
            if n != 1:
                print(f"speed-up {n} vs 1 worker(s): {walls[1] / w:.2f}x")


if __name__ == "__main__":
    main()
