"""numba compilation of the package's loop kernels (energies, tracing, cutter tests), one policy for all.

Kernels are compiled with an on-disk cache and numpy's division semantics (x/0 gives inf or NaN, as in
the numpy code such loops replace, instead of raising).  Where numba finds no writable cache directory
(neither the package's ``__pycache__`` nor the user cache nor ``NUMBA_CACHE_DIR``) they are compiled in
memory, once per process, with one warning.
"""

from __future__ import annotations

import warnings

from numba import njit

_uncached: list[str] = []  # set once the cache was found unavailable (one warning per process)


def compiled(fn):
    """``fn`` compiled with numba (module docstring): cached on disk when possible."""
    try:
        return njit(cache=True, error_model="numpy")(fn)
    except RuntimeError as exc:  # numba: "cannot cache function ...: no locator available"
        if _uncached:
            return njit(error_model="numpy")(fn)
        _uncached.append(fn.__name__)
        warnings.warn(
            f"numba cannot cache the compiled kernels ({exc}); they are compiled in every process "
            "(5-15 s). Set NUMBA_CACHE_DIR to a writable directory.",
            RuntimeWarning,
            stacklevel=2,
        )
        return njit(error_model="numpy")(fn)
