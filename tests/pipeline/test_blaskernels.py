"""The BLAS kernel pin: importing devfab before numpy fixes OpenBLAS's kernels, so a process on any
x86-64 machine with AVX2 computes what the pinned kernels compute, bit for bit; a user's own
setting is kept; the CPU check reads the flags."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

from pipeline.blaskernels import KERNELS, cpu_has_avx2

# a dot product and a matrix product whose last bits depend on the kernels' summation order
PROBE = """
import hashlib
import pipeline, numpy as np
from pipeline.blaskernels import blas_kernels_in_use
rng = np.random.default_rng(0)
a, b = rng.standard_normal(100003), rng.standard_normal(100003)
A = rng.standard_normal((301, 257))
print(blas_kernels_in_use(), (a @ b).hex(), hashlib.sha256((A @ A.T).tobytes()).hexdigest())
"""

pinnable = pytest.mark.skipif(platform.machine().lower() not in ("x86_64", "amd64") or not cpu_has_avx2(),
                              reason="the pin acts on x86-64 Linux machines with AVX2 only")


def _probe(coretype: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if coretype is not None:
        env["OPENBLAS_CORETYPE"] = coretype
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


@pinnable
def test_importing_devfab_first_pins_the_kernels_and_their_results():
    pinned, explicit = _probe(None), _probe(KERNELS)
    assert pinned[0] == KERNELS
    assert pinned == explicit


@pinnable
def test_without_the_pin_avx512_kernels_would_give_other_bits():
    if "avx512f" not in open("/proc/cpuinfo").read():
        pytest.skip("this CPU has no AVX-512 kernels to compare with")
    other = _probe("SkylakeX")
    assert other[0] == "SkylakeX"
    assert other[1:] != _probe(None)[1:]


@pinnable
def test_a_users_own_kernel_choice_is_kept():
    assert _probe("Prescott")[0] != KERNELS  # OpenBLAS reports its generic kernels for this name


def test_cpu_check_reads_the_flags_line(tmp_path):
    with_avx2, without = tmp_path / "a", tmp_path / "b"
    with_avx2.write_text("processor : 0\nflags\t\t: fpu sse2 avx fma avx2 bmi2\n")
    without.write_text("processor : 0\nflags\t\t: fpu sse2 avx\n")
    assert cpu_has_avx2(str(with_avx2))
    assert not cpu_has_avx2(str(without))
    assert not cpu_has_avx2(str(tmp_path / "missing"))
