"""One BLAS kernel family on every x86-64 machine, so runs are reproducible across CPUs.

OpenBLAS (the BLAS of numpy's and scipy's wheels) picks its kernels by CPU at load time: SkylakeX
kernels on an AVX-512 Intel Xeon, Haswell kernels on an AMD EPYC. The kernels sum in different
orders, the develop flow amplifies the last-bit differences, and the bundled example then ends with
15 pieces on one machine and 17 on the other (docs/decisions.md, 2026-12-24). Fixing the family to
Haswell (AVX2, on every x86-64 CPU since 2013) makes the numbers the same wherever the run happens.

The pin is an environment variable OpenBLAS reads when it loads, so it only acts when it is set
before numpy and scipy are imported: the CLI, the stage children and the sweep workers import this
package first. A value the user sets (``OPENBLAS_CORETYPE``) is kept.
"""

from __future__ import annotations

import os
import platform
import sys

KERNELS = "Haswell"


def cpu_has_avx2(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the CPU reports the AVX2 and FMA instructions the Haswell kernels need (Linux only:
    elsewhere the flags cannot be read without a library, and a wrong pin would crash the process
    with an illegal instruction, so False)."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    return {"avx2", "fma"} <= flags
    except OSError:
        return False
    return False


def pin_blas_kernels() -> str | None:
    """Set ``OPENBLAS_CORETYPE`` to :data:`KERNELS` on an x86-64 Linux machine with AVX2 unless it
    is already set, and only while numpy and scipy are not yet loaded (a later pin would not act).
    Returns the kernel family in force by this pin or the user's setting, None when none is."""
    if "OPENBLAS_CORETYPE" in os.environ:
        return os.environ["OPENBLAS_CORETYPE"]
    if "numpy" in sys.modules or "scipy" in sys.modules:
        return None
    if platform.machine().lower() not in ("x86_64", "amd64") or not cpu_has_avx2():
        return None
    os.environ["OPENBLAS_CORETYPE"] = KERNELS
    return KERNELS


def blas_kernels_in_use() -> str:
    """The kernel family each loaded OpenBLAS reports (``numpy``'s and ``scipy``'s, joined when they
    differ), or ``unknown`` when it cannot be read."""
    from threadpoolctl import threadpool_info

    archs = sorted({str(i.get("architecture")) for i in threadpool_info() if i.get("internal_api") == "openblas"})
    return "+".join(archs) or "unknown"
