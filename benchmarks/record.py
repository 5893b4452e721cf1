"""Benchmark records: every benchmark writes what it measured to ``benchmarks/records/<name>.json``.

A record holds the benchmark's name, the date, the machine (CPU count, model, load average, memory),
the Python and library versions, the git commit, and a list of cases (one dict of numbers per case).
README tables are generated from the records (``python benchmarks/readme_tables.py``) and the tests on
the bundled example compare their headline numbers with the recorded ones, so every number quoted
comes from a record, never from memory.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path
from typing import Any, Iterable, Mapping

from pipeline.blaskernels import blas_kernels_in_use

ROOT = Path(__file__).resolve().parents[1]
RECORDS = ROOT / "benchmarks" / "records"


def machine() -> dict:
    """What the numbers were measured on."""
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        mem = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (ValueError, OSError):
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"cpus": os.cpu_count(), "cpu_model": model, "memory_gib": mem, "load_average_1min": load,
            "system": platform.platform(), "python": platform.python_version(),
            "blas_kernels": blas_kernels_in_use()}


def versions() -> dict:
    """Versions of the libraries the pipeline's numbers depend on."""
    from pipeline.engine import package_versions

    return package_versions()


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                             timeout=10)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return out.stdout.strip() + ("+changes" if dirty else "") if out.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _plain(x: Any) -> Any:
    """JSON-ready values: numpy scalars and arrays to Python numbers and lists."""
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, Mapping):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def write_record(name: str, cases: Iterable[Mapping[str, Any]], **extra: Any) -> Path:
    """Write ``records/<name>.json`` (replacing the previous one) and return its path."""
    RECORDS.mkdir(parents=True, exist_ok=True)
    record = {"benchmark": name, "date": datetime.date.today().isoformat(), "commit": git_commit(),
              "machine": machine(), "versions": versions(), **_plain(extra), "cases": _plain(list(cases))}
    path = RECORDS / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1, sort_keys=False) + "\n")
    os.replace(tmp, path)
    print(f"record: {path.relative_to(ROOT)}")
    return path


def read_record(name: str) -> dict:
    """The record ``records/<name>.json``."""
    return json.loads((RECORDS / f"{name}.json").read_text())
