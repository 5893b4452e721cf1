"""Smoothing and interpolation with the smoothness energies of :mod:`pipeline.geometry.operators.laplacian`
and :mod:`pipeline.geometry.operators.hessian`.

Three entry points, each a sparse linear solve that is factorised once and reused for every
column of the right-hand side:

* :func:`smooth` — data smoothing (2.4)/(2.8)/(3.8): ``argmin_u uᵀQu + α (u-f)ᵀ M (u-f)``, i.e.
  ``(Q + αM) u = αMf``, for a scalar ``(n,)`` or vector ``(n, k)`` per-vertex field ``f``.
* :func:`interpolate` — scattered data interpolation (2.3)/(2.7): ``argmin_u uᵀQu`` subject to
  ``u[fixed] = values``, solved by eliminating the fixed unknowns.
* :func:`smooth_surface` — a smoothing flow on the vertex positions (§6.3.4.1): repeat
  ``V ← smooth(V, F, V, energy, α)`` with the energy rebuilt on the current surface.

``energy`` is one of :data:`ENERGIES` or an already assembled ``(n, n)`` sparse matrix ``Q``
(then it is used as given):

=====================  =====================================================================
``"curved_hessian"``   :func:`~pipeline.geometry.operators.hessian.curved_hessian_energy` (6.9): the
                       Hessian energy on curved surfaces, natural "as-linear-as-possible"
                       boundary conditions — holes and ragged boundaries do not bias the result.
``"hessian"``          :func:`~pipeline.geometry.operators.hessian.hessian_energy` (6.3): exact for
                       planar meshes, the "naive extension" on curved ones (also boundary-robust).
``"laplacian"``        :func:`~pipeline.geometry.operators.laplacian.laplacian_energy` (5.10) with zero
                       Neumann conditions baked in: isolines are pulled perpendicular to the
                       boundary (the boundary bias of §3.1).
``"laplacian_dirichlet"``  the Laplacian energy with the multiplier on interior vertices only;
                       only meaningful with boundary values fixed (:func:`interpolate`).
=====================  =====================================================================

Units.  ``E(u) = uᵀQu ≈ ∫ (second derivatives of u)²`` (no ½) scales like length⁻² and ``M``
like length², so ``α`` in :func:`smooth` has units of length⁻⁴: larger ``α`` = more fidelity,
less smoothing.  :func:`smooth_surface` takes a scale-free ``α`` instead (see there).

Solver.  ``scipy.sparse.linalg.splu`` with ``permc_spec="MMD_AT_PLUS_A"`` and
``options={"SymmetricMode": True}`` (the systems are symmetric positive (semi)definite), the factor
reused for all right-hand-side columns (``benchmarks/bench_operators.py`` times it against
``spsolve``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.operators.hessian import curved_hessian_energy, hessian_energy
from pipeline.geometry.operators.laplacian import laplacian_energy, mass_matrix

__all__ = [
    "ENERGIES",
    "energy_matrix",
    "factorize",
    "smooth",
    "interpolate",
    "smooth_surface",
]

ENERGIES = ("curved_hessian", "hessian", "laplacian", "laplacian_dirichlet")

#: SuperLU threshold for preferring the diagonal pivot: SuperLU's symmetric mode wants a small
#: value; the default 1.0 (partial pivoting) lets badly shaped triangles of noisy scans trigger
#: off-diagonal pivots with a large fill.
_DIAG_PIVOT_THRESH = 1e-3


def energy_matrix(V, F, energy) -> sp.csr_matrix:
    """The ``(n, n)`` energy matrix ``Q`` named by ``energy`` (see the module docstring).

    A sparse matrix passes through unchanged (after a shape check).
    """
    n = np.asarray(V).shape[0]
    if sp.issparse(energy):
        if energy.shape != (n, n):
            raise ValueError(f"energy matrix has shape {energy.shape}, expected ({n}, {n})")
        return sp.csr_matrix(energy)
    if energy == "curved_hessian":
        return curved_hessian_energy(V, F)
    if energy == "hessian":
        return hessian_energy(V, F)
    if energy == "laplacian":
        return laplacian_energy(V, F, boundary="neumann")
    if energy == "laplacian_dirichlet":
        return laplacian_energy(V, F, boundary="dirichlet")
    raise ValueError(
        f"unknown energy {energy!r}; use one of {', '.join(ENERGIES)} or pass a sparse matrix"
    )


def _splu(A):
    A = sp.csc_matrix(A)
    try:
        return spla.splu(
            A,
            permc_spec="MMD_AT_PLUS_A",
            options={"SymmetricMode": True, "DiagPivotThresh": _DIAG_PIVOT_THRESH},
        )
    except RuntimeError as err:  # "Factor is exactly singular"
        raise ValueError(f"the linear system is singular ({err})") from err


def factorize(A):
    """Sparse LU factorisation of a symmetric matrix ``A``; returns a ``solve(b)`` callable.

    ``splu`` with the ``MMD_AT_PLUS_A`` ordering (minimum degree on ``A + Aᵀ``),
    ``SymmetricMode`` and a small diagonal-pivot threshold (diagonal pivots preferred).  ``solve``
    accepts ``(n,)`` or ``(n, k)`` right-hand sides.  Raises ``ValueError`` if ``A`` is exactly
    singular.
    """
    return _splu(A).solve


#: smallest/largest |pivot| below this means the reduced system of :func:`interpolate` is
#: rank deficient (measured: ~1e-15 when a null vector is left free, ≥ 1e-8 otherwise)
_SINGULAR_PIVOT_RATIO = 1e-12


def _as_field(f, n: int, who: str) -> np.ndarray:
    f = np.asarray(f, dtype=np.float64)
    if f.ndim not in (1, 2) or f.shape[0] != n:
        raise ValueError(f"{who}: the field must have shape ({n},) or ({n}, k), got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError(f"{who}: the field contains NaN or infinite values")
    return f


def smooth(V, F, f, energy, alpha, *, mass: str = "voronoi") -> np.ndarray:
    """Smooth a per-vertex field: ``argmin_u uᵀQu + α (u−f)ᵀ M (u−f)``, (2.4)/(2.8)/(3.8).

    Solves ``(Q + αM) u = αMf`` with one factorisation for all columns.

    * ``f``: ``(n,)`` scalar or ``(n, k)`` vector field (e.g. ``V`` itself); the result has the
      same shape.
    * ``energy``: name from :data:`ENERGIES` or a sparse ``(n, n)`` matrix ``Q``.
    * ``alpha > 0``: fidelity weight in units of length⁻⁴ (α → ∞ returns ``f``; α → 0 returns
      the null-space projection: a constant for ``"laplacian"``, an affine function for the
      Hessians on planar meshes).
    * ``mass``: the lumped mass matrix kind of the fidelity term (``"voronoi"`` or
      ``"barycentric"``); the named energies always use their default (Voronoi) lumping.

    Affine ``f`` on a planar mesh is returned unchanged (to round-off) by both Hessian energies
    — their null space holds the affine functions and their natural boundary conditions do not
    bend it — while ``"laplacian"`` bends it near the boundary.
    """
    if not np.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"smooth: alpha must be a positive number, got {alpha!r}")
    n = np.asarray(V).shape[0]
    f = _as_field(f, n, "smooth")
    Q = energy_matrix(V, F, energy)
    M = mass_matrix(V, F, kind=mass)
    solve = factorize(Q + alpha * M)
    return solve(alpha * (M @ f))


def interpolate(V, F, energy, fixed_indices, fixed_values, *, rhs=None) -> np.ndarray:
    """Minimise ``uᵀQu − 2 bᵀu`` subject to ``u[fixed_indices] = fixed_values``, (2.3)/(2.7).

    With the default ``rhs=None`` (``b = 0``) this is smooth scattered-data interpolation: the
    smoothest function through the given values.  With ``rhs = M @ g`` it solves the discrete
    boundary-value problem ``Q u = M g`` on the free vertices (e.g. the biharmonic equation
    ``Δ²u = g`` with the Laplacian energy and the boundary fixed).

    The fixed unknowns are eliminated: ``Q_ff u_f = b_f − Q_fc u_c``, factorised once for all
    columns of ``fixed_values`` (``(k,)`` or ``(k, c)``).  The constraints must pin down the
    energy's null space (one value for ``"laplacian"``, three non-collinear vertices for the
    Hessians, the whole boundary for ``"laplacian_dirichlet"``), otherwise ``ValueError``.
    """
    n = np.asarray(V).shape[0]
    idx = np.asarray(fixed_indices, dtype=np.int64).ravel()
    if idx.size == 0:
        raise ValueError("interpolate: at least one fixed vertex is needed")
    if idx.min() < 0 or idx.max() >= n:
        raise ValueError(f"interpolate: fixed_indices must lie in [0, {n}), got {idx.min()}..{idx.max()}")
    if len(np.unique(idx)) != len(idx):
        raise ValueError("interpolate: fixed_indices contains duplicates")
    vals = np.asarray(fixed_values, dtype=np.float64)
    if vals.shape[0] != len(idx) or vals.ndim not in (1, 2):
        raise ValueError(
            f"interpolate: fixed_values must have shape ({len(idx)},) or ({len(idx)}, c), got {vals.shape}"
        )
    if not np.all(np.isfinite(vals)):
        raise ValueError("interpolate: fixed_values contains NaN or infinite values")
    Q = energy_matrix(V, F, energy).tocsr()
    fixed = np.zeros(n, dtype=bool)
    fixed[idx] = True
    free = np.flatnonzero(~fixed)
    out_shape = (n,) + vals.shape[1:]
    u = np.zeros(out_shape)
    u[idx] = vals
    if free.size == 0:
        return u
    b = -(Q[free][:, idx] @ vals)
    if rhs is not None:
        rhs = _as_field(rhs, n, "interpolate")
        b = b + (rhs[free] if rhs.ndim == vals.ndim else rhs[free].reshape(b.shape))
    Qff = Q[free][:, free]
    msg = (
        "interpolate: the fixed values do not determine a unique minimiser (the constraints miss "
        "part of the energy's null space); fix more, or non-collinear, vertices"
    )
    try:
        lu = _splu(Qff)
    except ValueError as err:
        raise ValueError(msg) from err
    piv = np.abs(lu.U.diagonal())
    if piv.min() <= _SINGULAR_PIVOT_RATIO * piv.max():
        raise ValueError(msg)
    uf = lu.solve(b)
    if not np.all(np.isfinite(uf)):
        raise ValueError(msg)
    u[free] = uf
    return u


def _mean_edge_length(V, F) -> float:
    from pipeline.geometry.core.topology import unique_edges

    E, _ = unique_edges(np.asarray(F, dtype=np.int64))
    return float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())


def smooth_surface(V, F, energy="curved_hessian", alpha=0.1, iterations=1, *, mass="voronoi"):
    """Smoothing flow on the vertex positions (§6.3.4.1): ``iterations`` steps of
    ``(Q(V) + α' M(V)) V_new = α' M(V) V`` with ``Q`` and ``M`` rebuilt on the current surface.

    This is the function the coarsen stage's ``presmooth: {energy, alpha, iterations}`` calls.

    * ``energy``: ``"curved_hessian"`` (default; recommended for scans — holes and ragged
      boundaries do not pull the surface, and curvature is accounted for), ``"hessian"`` (the
      naive extension, can leave artifacts in curved regions, Fig. 6.16) or ``"laplacian"`` (zero
      Neumann: rounds off / shrinks towards the boundary).  No vertex is held fixed: the
      boundary moves according to the energy's natural boundary conditions.
    * ``alpha > 0`` is **scale-free**, relative to the mesh resolution: ``α' = alpha / h⁴`` with
      ``h`` the input's mean edge length.  Roughly, detail shorter than ``h · alpha^(-1/4)`` is
      smoothed away: ``alpha = 1`` removes noise at the scale of an edge, ``1e-2`` at ~3 edges,
      ``1e-4`` at ~10 edges.  Larger = gentler.
    * ``iterations >= 0``: number of flow steps (0 returns a copy of ``V``).

    Returns the new ``(n, 3)`` positions (``F`` is unchanged).  Raises
    :class:`pipeline.errors.DegenerateMeshError` if the input (or a flow step) has zero-area
    faces or unreferenced vertices.
    """
    if energy not in ("curved_hessian", "hessian", "laplacian"):
        raise ValueError(
            f"smooth_surface: energy must be 'curved_hessian', 'hessian' or 'laplacian', got {energy!r}"
        )
    if not np.isfinite(alpha) or alpha <= 0:
        raise ValueError(f"smooth_surface: alpha must be a positive number, got {alpha!r}")
    if int(iterations) != iterations or iterations < 0:
        raise ValueError(f"smooth_surface: iterations must be a non-negative integer, got {iterations!r}")
    X = np.array(V, dtype=np.float64, copy=True)
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"smooth_surface: V must have shape (n, 3), got {X.shape}")
    if iterations == 0:
        return X
    h = _mean_edge_length(X, F)
    a = alpha / h**4
    for _ in range(int(iterations)):
        X = smooth(X, F, X, energy, a, mass=mass)
    return X
