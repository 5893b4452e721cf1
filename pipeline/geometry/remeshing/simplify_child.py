"""fast_simplification in a fresh child process, so its working memory goes back to the system.

The library keeps its working vectors (about 300 bytes a face) alive after it returns, and a fork
would count the caller's memory again; a fresh interpreter holds only the two arrays and the
library. :func:`simplify_in_child` streams the vertices and faces to ``python -m
pipeline.geometry.remeshing.simplify_child`` over its standard input and reads the result back from
its standard output (no temporary files): the same call, the same bits as in process.

Wire format, both ways: a header of little-endian int64, then the raw C-ordered arrays.
In: ``n_vertices, n_faces, target_faces, preserve_border``, vertices (float64, n×3), faces (int32, m×3).
Out: ``n_vertices, n_faces``, vertices (float64), faces (int64).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["simplify_in_child"]


def simplify_in_child(V, F, target_faces: int, preserve_border: bool = False):
    """``(Vd, Fd)`` of ``fast_simplification.simplify(V, F, target_reduction=1 - target_faces / len(F),
    preserve_border=...)`` computed in a child interpreter. Raises RuntimeError with the child's
    last error line if it fails."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int32)
    header = np.array([len(V), len(F), int(target_faces), int(bool(preserve_border))], dtype="<i8")
    root = str(Path(__file__).resolve().parents[3])   # the checkout or site-packages holding `pipeline`
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen([sys.executable, "-m", __name__], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=err, env=env)
        try:
            for a in (header, V, F):
                proc.stdin.write(memoryview(a).cast("B"))
            proc.stdin.close()
            counts = _read_array(proc.stdout, np.empty(2, dtype="<i8"))
            Vd = _read_array(proc.stdout, np.empty((int(counts[0]), 3), dtype=np.float64))
            Fd = _read_array(proc.stdout, np.empty((int(counts[1]), 3), dtype=np.int64))
        except (BrokenPipeError, EOFError):
            Vd = Fd = None
        finally:
            code = proc.wait()
        if code != 0 or Vd is None:
            err.seek(0)
            lines = err.read().decode(errors="replace").strip().splitlines()
            raise RuntimeError(f"fast_simplification in a child process failed (exit {code}): "
                               f"{lines[-1] if lines else 'no message'}")
    return Vd, Fd


def _read_array(stream, out: np.ndarray) -> np.ndarray:
    """Fill ``out`` from ``stream`` (raises EOFError if the stream ends first)."""
    view, got = memoryview(out).cast("B"), 0
    while got < len(view):
        n = stream.readinto(view[got:])
        if not n:
            raise EOFError("the child's output ended early")
        got += n
    return out


def _main() -> None:
    import fast_simplification

    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    nv, nf, target, border = (int(x) for x in _read_array(stdin, np.empty(4, dtype="<i8")))
    V = _read_array(stdin, np.empty((nv, 3), dtype=np.float64))
    F = _read_array(stdin, np.empty((nf, 3), dtype=np.int32))
    options = {"preserve_border": True} if border else {}
    Vd, Fd = fast_simplification.simplify(V, F, target_reduction=1.0 - target / nf, **options)
    Vd = np.ascontiguousarray(Vd, dtype=np.float64)
    Fd = np.ascontiguousarray(Fd, dtype=np.int64)
    for a in (np.array([len(Vd), len(Fd)], dtype="<i8"), Vd, Fd):
        stdout.write(memoryview(a).cast("B"))
    stdout.flush()


if __name__ == "__main__":
    _main()
