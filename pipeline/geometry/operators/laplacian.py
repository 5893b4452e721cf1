"""The cotan Laplacian, the mass matrices and the mixed-FEM Laplacian energy (thesis §5.1), and the
per-face geometry and input checks the Hessian energies (:mod:`.hessian`) share with them.

All matrices are ``scipy.sparse.csr_matrix`` (float64).  Equation numbers refer to the thesis in
``/work/shared/reference/smoothness-energies-thesis.txt`` (chapters 2, 5.1, 6.1-6.3).

Energy convention (:func:`laplacian_energy` and the Hessian energies of :mod:`.hessian`): the returned matrix ``Q`` (``n x n``, symmetric positive
semidefinite) defines ``E(u) = uᵀ Q u`` **with no factor ½**, and ``uᵀ Q u`` approximates the
integral of the squared quantity itself, e.g. ``∫ (Δu)² dx`` or ``∫ |∇du|² + κ|du|² dx``.  (The
thesis writes the continuous energies with a ½ and then drops it in the discrete forms (5.10),
(6.3), (6.9); we follow the discrete forms.)  So on the unit sphere the generalised Rayleigh
quotient ``uᵀQu / uᵀMu`` of a linear function is ≈ 4 = (l(l+1))² for l = 1.

Sign convention of the Laplacian: :func:`cotan_laplacian` returns the *negative* semidefinite
matrix (libigl's ``cotmatrix`` convention), i.e. minus the positive semidefinite (5.4).  The sign
does not matter for ``Q = Lᵀ M⁻¹ L``.

Assembly is vectorised over faces: each operator is built from per-face local blocks written as
concatenated (row, col, value) triplets and summed by a single COO → CSR conversion.

Input checking: every public function raises :class:`pipeline.errors.DegenerateMeshError` for
zero-area faces or vertices no face references (both would put ``inf``/``NaN`` into ``M⁻¹``), and
``ValueError`` for malformed arrays (:func:`checked_mesh`, :func:`face_geometry`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core.topology import boundary_vertex_mask

__all__ = [
    "cotan_laplacian",
    "mass_matrix",
    "laplacian_energy",
    "MASS_KINDS",
    "checked_mesh",
    "face_geometry",
    "lumped_mass_from_geometry",
    "sparse_from_triplets",
    "symmetric_part",
]

MASS_KINDS = ("voronoi", "barycentric", "full")

#: a face whose doubled area is below this fraction of its longest squared edge is "zero-area"
_DEGENERATE_RTOL = 1e-14


# ---------------------------------------------------------------------------------------------
# input checking and per-face geometry
# ---------------------------------------------------------------------------------------------


def checked_mesh(V, F, *, who: str) -> tuple[np.ndarray, np.ndarray, int]:
    """Validate ``V, F``; return ``(V3, F, dim)`` with ``V3`` padded to 3-D coordinates.

    2-D input is embedded in the plane z = 0 (every operator here is invariant under that).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] not in (2, 3):
        raise ValueError(f"{who}: V must have shape (n, 2) or (n, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0:
        raise ValueError(f"{who}: F must have shape (m, 3) with m > 0, got {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"{who}: F must hold integer vertex indices, got dtype {F.dtype}")
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = V.shape[0]
    if F.min() < 0 or F.max() >= n:
        raise ValueError(f"{who}: F refers to vertex {int(F.max())} but V has only {n} rows")
    if not np.all(np.isfinite(V)):
        raise ValueError(f"{who}: V contains NaN or infinite coordinates")
    dim = V.shape[1]
    if dim == 2:
        V = np.column_stack([V, np.zeros(n)])
    used = np.bincount(F.ravel(), minlength=n) > 0
    if not used.all():
        bad = np.flatnonzero(~used)
        raise DegenerateMeshError(
            f"{who}: {len(bad)} vertices are not referenced by any face (first: vertex {bad[0]}); "
            "remove unreferenced vertices before building operators."
        )
    return V, F, dim


def face_geometry(V3: np.ndarray, F: np.ndarray, *, who: str):
    """Edge vectors ``e (m,3,3)`` (``e[:, i]`` = edge opposite corner i, along the face),
    squared lengths ``l2 (m,3)``, doubled areas ``dblA (m,)`` and corner cotangents ``cot (m,3)``.

    Raises :class:`DegenerateMeshError` on zero-area faces.
    """
    # coordinate-major (3, m) arrays: contiguous rows make the per-face arithmetic fast
    VT = np.ascontiguousarray(V3.T)
    p0, p1, p2 = VT[:, F[:, 0]], VT[:, F[:, 1]], VT[:, F[:, 2]]
    e0, e1, e2 = p2 - p1, p0 - p2, p1 - p0

    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    l2 = np.stack([dot(e0, e0), dot(e1, e1), dot(e2, e2)], axis=1)
    cx = e0[1] * e1[2] - e0[2] * e1[1]
    cy = e0[2] * e1[0] - e0[0] * e1[2]
    cz = e0[0] * e1[1] - e0[1] * e1[0]
    dblA = np.sqrt(cx * cx + cy * cy + cz * cz)
    bad = dblA <= _DEGENERATE_RTOL * np.maximum(np.maximum(l2[:, 0], l2[:, 1]), l2[:, 2])
    if bad.any():
        idx = np.flatnonzero(bad)
        raise DegenerateMeshError(
            f"{who}: {len(idx)} faces have zero area (first: face {idx[0]} = vertices "
            f"{F[idx[0]].tolist()}); remove or repair degenerate faces before building operators."
        )
    # cot θ_i = (u · w) / |u × w| for the two edges u = e_{i+2}, w = -e_{i+1} leaving corner i
    inv = 1.0 / dblA
    cot = np.stack([-dot(e1, e2) * inv, -dot(e2, e0) * inv, -dot(e0, e1) * inv], axis=1)
    e = _LazyEdges(e0, e1, e2)
    return e, l2, dblA, cot


class _LazyEdges:
    """Edge vectors of :func:`face_geometry`, stacked to ``(m, 3, 3)`` only when asked for."""

    def __init__(self, *edges):
        self._edges = edges

    def array(self) -> np.ndarray:
        return np.stack([x.T for x in self._edges], axis=1)


def sparse_from_triplets(rows, cols, vals, shape) -> sp.csr_matrix:
    """Sum concatenated triplets into a CSR matrix (duplicates are added)."""
    A = sp.coo_matrix((np.ravel(vals), (np.ravel(rows), np.ravel(cols))), shape=shape).tocsr()
    A.sum_duplicates()
    return A


def symmetric_part(Q: sp.csr_matrix) -> sp.csr_matrix:
    """Remove the round-off asymmetry left by sparse products (exactly symmetric result)."""
    return ((Q + Q.T) * 0.5).tocsr()


# ---------------------------------------------------------------------------------------------
# cotan Laplacian and mass matrices (§5.1.2)
# ---------------------------------------------------------------------------------------------


def _cotan_from_geometry(F, cot, n) -> sp.csr_matrix:
    w = (0.5 * cot).ravel()  # weight of the edge opposite each corner
    j = F[:, [1, 2, 0]].ravel()
    k = F[:, [2, 0, 1]].ravel()
    diag = -(np.bincount(j, weights=w, minlength=n) + np.bincount(k, weights=w, minlength=n))
    ar = np.arange(n)
    rows = np.concatenate([j, k, ar])
    cols = np.concatenate([k, j, ar])
    return sparse_from_triplets(rows, cols, np.concatenate([w, w, diag]), (n, n))


def cotan_laplacian(V, F) -> sp.csr_matrix:
    """Cotangent Laplacian ``L`` (``n x n``, symmetric, **negative** semidefinite).

    ``L_ij = ½ (cot α_ij + cot β_ij)`` for each edge ij (one term on a boundary edge) and
    ``L_ii = -Σ_{j≠i} L_ij`` — the negative of the positive semidefinite stiffness matrix
    ``∫ ∇φ_i · ∇φ_j`` of (5.2)/(5.4).  ``-uᵀ L u`` ≈ ``∫ |∇u|²`` (no ½); rows sum to zero.
    Works for ``V`` with 2 or 3 columns.  Equal to ``igl.cotmatrix``.
    """
    V3, F, _ = checked_mesh(V, F, who="cotan_laplacian")
    _, _, _, cot = face_geometry(V3, F, who="cotan_laplacian")
    return _cotan_from_geometry(F, cot, len(V3))


def lumped_mass_from_geometry(F, l2, dblA, cot, n, kind: str) -> np.ndarray:
    """Diagonal of the lumped mass matrix from per-face geometry already at hand.

    Same formulas as :func:`pipeline.geometry.core.quantities.vertex_areas` (checked against it in
    the tests), evaluated here from the cotangents the operators need anyway, so that assembly
    does not recompute angles, lengths and areas several times.
    """
    A = 0.5 * dblA
    if kind == "barycentric":
        return np.bincount(F.ravel(), weights=np.repeat(A / 3.0, 3), minlength=n)
    if kind != "voronoi":
        raise ValueError(f"lumped mass kind must be 'voronoi' or 'barycentric', got {kind!r}")
    # corner i of a non-obtuse face: ⅛ (l_j² cot θ_j + l_k² cot θ_k); obtuse face: A/2 at the
    # obtuse corner, A/4 at the others (Meyer et al. 2003)
    lc = l2 * cot
    Ac = (lc[:, [1, 2, 0]] + lc[:, [2, 0, 1]]) / 8.0
    obtuse = cot < 0.0
    tri = obtuse.any(axis=1)
    if tri.any():
        Ac[tri] = np.where(obtuse[tri], A[tri, None] / 2.0, A[tri, None] / 4.0)
    return np.bincount(F.ravel(), weights=Ac.ravel(), minlength=n)


def mass_matrix(V, F, kind: str = "voronoi") -> sp.csr_matrix:
    """Mass matrix ``M`` (``n x n``) of piecewise linear hat functions (§5.1.2).

    * ``"full"``: the consistent mass matrix ``M_ij = ∫ φ_i φ_j`` of (5.5): per face ``A_f/6`` on
      the diagonal and ``A_f/12`` off it (rows sum to the one-third areas of (5.5)).
    * ``"barycentric"``: lumped (5.5): ``M_ii = ⅓ Σ_{f∋i} A_f``.
    * ``"voronoi"`` (default): lumped mixed Voronoi areas (Meyer et al. 2003), see
      :func:`pipeline.geometry.core.quantities.vertex_areas`; the lumping libigl uses by default.

    All three integrate constants exactly: ``1ᵀ M 1`` = surface area.  Equal to
    ``igl.massmatrix`` with the corresponding ``MASSMATRIX_TYPE_*``.
    """
    V3, F, _ = checked_mesh(V, F, who="mass_matrix")
    _, l2, dblA, cot = face_geometry(V3, F, who="mass_matrix")
    n = len(V3)
    if kind == "full":
        A = 0.5 * dblA
        r = np.repeat(F, 3, axis=1).ravel()
        c = np.tile(F, (1, 3)).ravel()
        w = np.where(np.tile(np.eye(3, dtype=bool).ravel(), len(F)), 1.0 / 6.0, 1.0 / 12.0)
        return sparse_from_triplets(r, c, w * np.repeat(A, 9), (n, n))
    if kind not in MASS_KINDS:
        raise ValueError(f"mass_matrix kind must be one of {MASS_KINDS}, got {kind!r}")
    return sp.diags(lumped_mass_from_geometry(F, l2, dblA, cot, n, kind), format="csr")


# ---------------------------------------------------------------------------------------------
# Laplacian energy, mixed FEM (§5.1.3)
# ---------------------------------------------------------------------------------------------


def laplacian_energy(V, F, boundary: str = "neumann", *, mass: str = "voronoi") -> sp.csr_matrix:
    """Laplacian energy ``Q`` with ``uᵀQu ≈ ∫ (Δu)² dx`` (no ½), mixed FEM (5.8)-(5.10).

    * ``boundary="neumann"``: ``Q = Lᵀ M⁻¹ L`` (5.10), the multiplier (``v = M⁻¹ L u`` ≈ Δu)
      living on *all* vertices; minimisers satisfy zero Neumann conditions ("baked in").  With
      values additionally fixed on the boundary this is the clamped problem u = ∂u/∂n = 0 of
      (5.12)/(5.13).
    * ``boundary="dirichlet"``: ``Q = L_{I,:}ᵀ M_II⁻¹ L_{I,:}``, the multiplier on interior
      vertices ``I`` only (Δu = 0 on the boundary, the condition (2.10)).  Boundary values
      must then be fixed (e.g. with :func:`pipeline.geometry.operators.smoothing.interpolate`);
      unconstrained, every discrete harmonic function has zero energy.

    ``L`` is :func:`cotan_laplacian`, ``M`` the lumped :func:`mass_matrix` of kind ``mass``
    (``"voronoi"`` or ``"barycentric"``).  On a closed surface both variants coincide.  The
    ``"neumann"`` variant equals ``gpytoolbox.biharmonic_energy(V, F)``
    (``bc="mixedfem_zero_neumann"``) for ``mass="voronoi"``.
    """
    who = "laplacian_energy"
    if boundary not in ("neumann", "dirichlet"):
        raise ValueError(f"{who}: boundary must be 'neumann' or 'dirichlet', got {boundary!r}")
    V3, F, _ = checked_mesh(V, F, who=who)
    n = len(V3)
    _, l2, dblA, cot = face_geometry(V3, F, who=who)
    L = _cotan_from_geometry(F, cot, n)
    m = lumped_mass_from_geometry(F, l2, dblA, cot, n, mass)
    if boundary == "dirichlet":
        interior = ~boundary_vertex_mask(F, n)
        L = L[np.flatnonzero(interior)]
        m = m[interior]
    Q = L.T.tocsr() @ (sp.diags(1.0 / m) @ L) if boundary == "dirichlet" else L @ (sp.diags(1.0 / m) @ L)
    return symmetric_part(Q.tocsr())
