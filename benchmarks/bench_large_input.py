"""Benchmark of a scan-sized input: a ~4.4M-face OBJ read and cleaned, and ``devfab run --until coarsen``.

The file is generated in a temporary folder (never committed): the bundled bunny 4-1 midpoint
subdivided three times (70k -> 4.4M faces, its five holes kept) with every vertex moved by a
seeded Gaussian of 0.05 x the subdivided mean edge length (scanner noise, so no two faces are
coplanar), written with six decimals (~150 MB). Each case runs in a child process; the peak memory
is that child's ``ru_maxrss`` (``os.wait4``: the largest resident set of the child and the
processes it waited for, e.g. the stage's forked worker), the time is the child's wall time, the
fastest of ``--repeats`` runs (all are recorded).

Cases: ``read_mesh`` (read + clean + validate), and ``devfab run --until coarsen`` with
``coarsen.target_faces`` = 1500 into an empty output folder (reading the input included). Prints
one line per case and writes ``benchmarks/records/large_input.json``.

    python benchmarks/bench_large_input.py [--keep DIR] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.record import write_record  # noqa: E402

READ = ("import sys, time; from pipeline.io import read_mesh; t = time.perf_counter(); "
        "V, F, rep = read_mesh(sys.argv[1]); "
        "print(len(V), len(F), rep['boundary_loops'], rep['genus'], time.perf_counter() - t)")


def scan_like_obj(path: Path, rounds: int = 3, noise: float = 0.05, seed: int = 0) -> tuple[int, int]:
    """Write the subdivided, noisy bunny to ``path``; returns (vertices, faces)."""
    from pipeline.geometry.core.subdivision import midpoint_subdivide
    from pipeline.io import read_mesh

    V, F, _ = read_mesh(ROOT / "tests" / "data" / "bunny.obj")
    for _ in range(rounds):
        V, F = midpoint_subdivide(V, F)
    h = float(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean())
    V = V + noise * h * np.random.default_rng(seed).standard_normal(V.shape)
    with open(path, "w") as fh:
        np.savetxt(fh, V, fmt="v %.6f %.6f %.6f")
        np.savetxt(fh, F + 1, fmt="f %d %d %d")
    return len(V), len(F)


def child(cmd: list[str]) -> tuple[float, float, str]:
    """Run ``cmd`` (a :func:`wrapped` command); returns (wall seconds, peak resident memory of the
    wrapped child in MiB, stdout)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{err[-2000:]}")
    peak = json.loads(err.strip().splitlines()[-1])["maxrss_kib"] / 1024
    return dt, peak, out


def wrapped(cmd: list[str]) -> list[str]:
    """``cmd`` under a wrapper that prints the child's peak memory (``os.wait4``) as the last stderr line."""
    code = ("import json, os, subprocess, sys; p = subprocess.Popen(sys.argv[1:]); "
            "_, status, ru = os.wait4(p.pid, 0); code = os.waitstatus_to_exitcode(status); "
            "print(json.dumps({'maxrss_kib': ru.ru_maxrss}), file=sys.stderr); sys.exit(code)")
    return [sys.executable, "-c", code, *cmd]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, help="folder for the generated OBJ and the run (kept)")
    ap.add_argument("--target", type=int, default=1500, help="coarsen.target_faces")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each case; the fastest is the one recorded "
                    "(the machine is shared), the peak memory is the largest")
    args = ap.parse_args(argv)
    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="devfab-large-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        obj = folder / "bunny_x64_noisy.obj"
        t0 = time.perf_counter()
        nv, nf = scan_like_obj(obj)
        mb = obj.stat().st_size / 1e6
        print(f"generated {obj.name}: {nv:,} vertices, {nf:,} faces, {mb:.0f} MB in {time.perf_counter() - t0:.1f} s",
              flush=True)
        cases = []
        reads = [child(wrapped([sys.executable, "-c", READ, str(obj)])) for _ in range(args.repeats)]
        dt, peak, out = min(reads)
        n_v, n_f, loops, genus, inner = out.split()
        print(f"read_mesh               {dt:7.2f} s wall ({float(inner):.2f} s in read_mesh)  peak {peak:7.0f} MiB",
              flush=True)
        cases.append({"case": "read_mesh (read + clean)", "faces_in": nf, "file_mb": round(mb, 1),
                      "seconds": round(dt, 2), "seconds_all": [round(r[0], 2) for r in reads],
                      "read_mesh_seconds": round(float(inner), 2), "peak_mib": round(max(r[1] for r in reads)),
                      "faces": int(n_f), "boundary_loops": int(loops), "genus": int(genus)})
        out_dir = folder / "out"
        cmd = [sys.executable, "-m", "pipeline.cli", "run", "--input", str(obj), "--out", str(out_dir), "--until",
               "coarsen", "--set", f"coarsen.target_faces={args.target}", "--force", "--quiet"]
        runs = []
        for _ in range(args.repeats):
            shutil.rmtree(out_dir, ignore_errors=True)  # a cached input would skip the reading
            runs.append(child(wrapped(cmd))[:2])
        dt, peak = min(runs)
        manifest = json.loads(next(p / "manifest.json" for p in out_dir.iterdir()
                                   if (p / "manifest.json").exists()).read_text())
        m = manifest["stages"]["coarsen"]["metrics"]
        print(f"--until coarsen         {dt:7.2f} s wall  peak {peak:7.0f} MiB  -> {int(m['faces'])} faces, "
              f"min angle {m['min_angle_deg']:.1f}, Hausdorff/diag {m['hausdorff_over_diag']:.4%}, "
              f"loops {int(m['boundary_loops'])}", flush=True)
        cases.append({"case": f"devfab run --until coarsen (target {args.target})", "faces_in": nf,
                      "seconds": round(dt, 2), "seconds_all": [round(r[0], 2) for r in runs],
                      "peak_mib": round(max(r[1] for r in runs)),
                      "coarsen_stage_seconds": round(manifest["stages"]["coarsen"]["seconds"], 2),
                      **{k: m[k] for k in ("faces", "min_angle_deg", "share_30_90", "hausdorff_over_diag",
                                           "boundary_loops_in", "boundary_loops")}})
        write_record("large_input", cases, noise_over_edge_length=0.05, subdivision_rounds=3)
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
