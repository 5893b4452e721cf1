"""fast_simplification in a child interpreter: the same bits as in process, its memory returned, and
a clear error when the child fails."""

import os
import resource

import numpy as np
import pytest

from tests.meshdata import shared_mesh
from pipeline.geometry.remeshing.simplify_child import simplify_in_child


@pytest.fixture(scope="module")
def bunny():
    return shared_mesh("bunny")


@pytest.mark.parametrize("border", [False, True])
def test_child_gives_the_in_process_result_bit_for_bit(bunny, border):
    import fast_simplification

    V, F = bunny
    options = {"preserve_border": True} if border else {}
    Vi, Fi = fast_simplification.simplify(np.array(V, order="C"), np.array(F, dtype=np.int32, order="C"),
                                          target_reduction=1.0 - 3000 / len(F), **options)
    Vc, Fc = simplify_in_child(V, F, 3000, preserve_border=border)
    assert Vc.dtype == np.float64 and Fc.dtype == np.int64
    assert np.array_equal(Vc, Vi) and np.array_equal(Fc, np.asarray(Fi, dtype=np.int64))


def _resident_kib() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * resource.getpagesize() / 1024


@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="needs Linux /proc")
def test_the_working_memory_stays_in_the_child(bunny):
    """The caller's resident set does not keep the library's working vectors (in process it keeps
    about 300 bytes a face after returning); the child's peak, measured by the kernel, held them."""
    V, F = bunny
    V = np.tile(V, (8, 1)) + np.repeat(np.arange(8.0), len(V))[:, None]   # 8 copies: ~560k faces
    F = np.concatenate([F + k * len(bunny[0]) for k in range(8)])
    own_before = _resident_kib()
    Vc, Fc = simplify_in_child(V, F, 20000)
    own_after = _resident_kib()
    child_peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    input_kib = (V.nbytes + F.nbytes) / 1024
    assert len(Fc) <= 20000 * 1.05
    assert child_peak > input_kib            # the child held the mesh and the library's vectors
    assert own_after - own_before < input_kib  # the caller gained less than one more copy of the input


def test_a_failing_child_raises_with_its_message():
    """A target above the face count is a reduction below 0, which the library refuses with a
    ValueError in the child: the caller gets it as a RuntimeError with the child's last error line.
    (An out-of-range face index is no test: the library reads past the array, which crashes the
    child on some runs and not on others.)"""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=2)
    with pytest.raises(RuntimeError, match=r"child process failed \(exit 1\): ValueError: .*target_reduction"):
        simplify_in_child(np.asarray(s.vertices), np.asarray(s.faces), 2 * len(s.faces))
