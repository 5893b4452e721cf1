"""Sparse finite-element operators on triangle meshes and the smoothness energies built from them.

All matrices are ``scipy.sparse.csr_matrix`` (float64).  Equation numbers refer to the thesis in
``/work/shared/reference/smoothness-energies-thesis.txt`` (chapters 2, 5.1, 6.1-6.3).

Energy convention (all three energies): the returned matrix ``Q`` (``n x n``, symmetric positive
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
``ValueError`` for malformed arrays.  :func:`curved_hessian_energy` additionally needs an
edge-manifold, consistently oriented mesh.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core.topology import boundary_vertex_mask, unique_edges
from pipeline.geometry.core.quantities import angle_defect

__all__ = [
    "cotan_laplacian",
    "mass_matrix",
    "laplacian_energy",
    "hessian_energy",
    "curved_hessian_energy",
    "MASS_KINDS",
]

MASS_KINDS = ("voronoi", "barycentric", "full")

#: faces per chunk when building per-face 6x6 blocks (keeps temporaries cache-sized)
_CHUNK = 32768

#: a face whose doubled area is below this fraction of its longest squared edge is "zero-area"
_DEGENERATE_RTOL = 1e-14


# ---------------------------------------------------------------------------------------------
# input checking and per-face geometry
# ---------------------------------------------------------------------------------------------


def _check_mesh(V, F, *, who: str) -> tuple[np.ndarray, np.ndarray, int]:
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


def _face_geometry(V3: np.ndarray, F: np.ndarray, *, who: str):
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
    """Edge vectors of :func:`_face_geometry`, stacked to ``(m, 3, 3)`` only when asked for."""

    def __init__(self, *edges):
        self._edges = edges

    def array(self) -> np.ndarray:
        return np.stack([x.T for x in self._edges], axis=1)


def _csr(rows, cols, vals, shape) -> sp.csr_matrix:
    """Sum concatenated triplets into a CSR matrix (duplicates are added)."""
    A = sp.coo_matrix((np.ravel(vals), (np.ravel(rows), np.ravel(cols))), shape=shape).tocsr()
    A.sum_duplicates()
    return A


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
    return _csr(rows, cols, np.concatenate([w, w, diag]), (n, n))


def cotan_laplacian(V, F) -> sp.csr_matrix:
    """Cotangent Laplacian ``L`` (``n x n``, symmetric, **negative** semidefinite).

    ``L_ij = ½ (cot α_ij + cot β_ij)`` for each edge ij (one term on a boundary edge) and
    ``L_ii = -Σ_{j≠i} L_ij`` — the negative of the positive semidefinite stiffness matrix
    ``∫ ∇φ_i · ∇φ_j`` of (5.2)/(5.4).  ``-uᵀ L u`` ≈ ``∫ |∇u|²`` (no ½); rows sum to zero.
    Works for ``V`` with 2 or 3 columns.  Equal to ``igl.cotmatrix``.
    """
    V3, F, _ = _check_mesh(V, F, who="cotan_laplacian")
    _, _, _, cot = _face_geometry(V3, F, who="cotan_laplacian")
    return _cotan_from_geometry(F, cot, len(V3))


def _lumped_mass_from_geometry(F, l2, dblA, cot, n, kind: str) -> np.ndarray:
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


def _lumped_mass(V3, F, kind: str) -> np.ndarray:
    _, l2, dblA, cot = _face_geometry(V3, F, who="mass_matrix")
    return _lumped_mass_from_geometry(F, l2, dblA, cot, len(V3), kind)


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
    V3, F, _ = _check_mesh(V, F, who="mass_matrix")
    _, l2, dblA, cot = _face_geometry(V3, F, who="mass_matrix")
    n = len(V3)
    if kind == "full":
        A = 0.5 * dblA
        r = np.repeat(F, 3, axis=1).ravel()
        c = np.tile(F, (1, 3)).ravel()
        w = np.where(np.tile(np.eye(3, dtype=bool).ravel(), len(F)), 1.0 / 6.0, 1.0 / 12.0)
        return _csr(r, c, w * np.repeat(A, 9), (n, n))
    if kind not in MASS_KINDS:
        raise ValueError(f"mass_matrix kind must be one of {MASS_KINDS}, got {kind!r}")
    return sp.diags(_lumped_mass_from_geometry(F, l2, dblA, cot, n, kind), format="csr")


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
    V3, F, _ = _check_mesh(V, F, who=who)
    n = len(V3)
    _, l2, dblA, cot = _face_geometry(V3, F, who=who)
    L = _cotan_from_geometry(F, cot, n)
    m = _lumped_mass_from_geometry(F, l2, dblA, cot, n, mass)
    if boundary == "dirichlet":
        interior = ~boundary_vertex_mask(F, n)
        L = L[np.flatnonzero(interior)]
        m = m[interior]
    Q = L.T.tocsr() @ (sp.diags(1.0 / m) @ L) if boundary == "dirichlet" else L @ (sp.diags(1.0 / m) @ L)
    return _symmetrize(Q.tocsr())


def _symmetrize(Q: sp.csr_matrix) -> sp.csr_matrix:
    """Remove the round-off asymmetry left by sparse products (exactly symmetric result)."""
    return ((Q + Q.T) * 0.5).tocsr()


# ---------------------------------------------------------------------------------------------
# flat Hessian energy, mixed FEM (§6.1.2)
# ---------------------------------------------------------------------------------------------


def _hat_gradients(e: np.ndarray, dblA: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Gradients ``∇φ_i`` of the hat functions in each face, ``(m, 3 corners, 3 coords)``.

    ``∇φ_i = (n̂ × e_i) / (2A)``: perpendicular to the opposite edge ``e_i``, pointing at corner
    ``i``, of length ``1/h_i``.
    """
    return np.cross(normal[:, None, :], e) / dblA[:, None, None]


def hessian_energy(V, F, *, mass: str = "voronoi") -> sp.csr_matrix:
    """Flat Hessian energy ``Q`` with ``uᵀQu ≈ ∫ |Hess u|²_F dx`` (no ½), mixed FEM (6.1)-(6.3).

    ``Q = Gᵀ A D M̂⁻¹ Dᵀ A G`` (6.3): ``G`` the per-face gradient of hat functions, ``A`` the
    face areas, ``D`` the matrix divergence acting on a ``d x d`` matrix field with one hat
    function per entry *on interior vertices only* (the multiplier is zero on the boundary, so the
    Hessian's natural "as-linear-as-possible" boundary conditions are not disturbed), ``M̂`` the
    lumped mass matrix of interior vertices repeated ``d²`` times.  Written out,
    ``Q = Σ_{a,b} B_abᵀ M_II⁻¹ B_ab`` with ``B_ab = (G_b)_{:,I}ᵀ A G_a`` for coordinate
    directions ``a, b``.

    For planar meshes (``V`` with 2 columns, or 3 columns in a plane) this discretises the
    Hessian energy; affine functions are in the null space.  For a curved surface it is the
    "naive extension to R³" of §6.1.2, which is less biased by the boundary than
    :func:`laplacian_energy` but does **not** discretise ``E_H`` there (use
    :func:`curved_hessian_energy`).  Equal to ``igl.hessian_energy`` for ``mass="voronoi"``.
    """
    who = "hessian_energy"
    V3, F, dim = _check_mesh(V, F, who=who)
    e, l2, dblA, cot = _face_geometry(V3, F, who=who)
    e = e.array()
    n, m = len(V3), len(F)
    normal = np.cross(e[:, 0], e[:, 1]) / dblA[:, None]
    g = _hat_gradients(e, dblA, normal)[:, :, :dim]  # (m, 3, d)
    A = 0.5 * dblA
    interior = ~boundary_vertex_mask(F, n)
    nI = int(interior.sum())
    if nI == 0:
        return sp.csr_matrix((n, n))
    idx = np.full(n, -1, dtype=np.int64)
    idx[interior] = np.arange(nI)
    w_int = 1.0 / _lumped_mass_from_geometry(F, l2, dblA, cot, n, mass)[interior]
    # Q = Σ_ab B_abᵀ M_II⁻¹ B_ab, B_ab = C_bᵀ A G_a with C_b = (G_b)_{:,I}, regrouped as
    # Q = Σ_a G_aᵀ S G_a with the face-face matrix S = Σ_b A C_b M_II⁻¹ C_bᵀ A = H W Hᵀ,
    # H = [A C_x, A C_y, ...] (m x d·nI).  Three sparse products instead of d² of them.
    rv = idx[F]
    keep = rv >= 0
    fr = np.broadcast_to(np.arange(m)[:, None], (m, 3))[keep]
    rvk = rv[keep]
    Hrows = np.tile(fr, dim)
    Hcols = np.concatenate([b * nI + rvk for b in range(dim)])
    Hvals = np.concatenate([(A[:, None] * g[:, :, b])[keep] for b in range(dim)])
    H = _csr(Hrows, Hcols, Hvals, (m, dim * nI))
    S = (H @ sp.diags(np.tile(w_int, dim)) @ H.T).tocsr()
    rows = np.repeat(np.arange(m), 3)
    Q = None
    for a in range(dim):
        Ga = _csr(rows, F.ravel(), g[:, :, a].ravel(), (m, n))
        term = Ga.T @ (S @ Ga)
        Q = term if Q is None else Q + term
    return _symmetrize(Q.tocsr())


# ---------------------------------------------------------------------------------------------
# curved Hessian energy on Crouzeix-Raviart one-forms (§6.2-6.3)
# ---------------------------------------------------------------------------------------------


def _rot90(x: np.ndarray) -> np.ndarray:
    """Rotate 2-D vectors (last axis) by +90° (counter-clockwise)."""
    return np.stack([-x[..., 1], x[..., 0]], axis=-1)


def _pair_dots(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``out[f, a, b] = X[f, a] · Y[f, b]`` for 2-D vectors (faster than einsum for tiny dims)."""
    out = X[:, :, None, 0] * Y[:, None, :, 0]
    out += X[:, :, None, 1] * Y[:, None, :, 1]
    return out


def curved_hessian_energy(V, F) -> sp.csr_matrix:
    """Curved Hessian energy ``Q`` with ``uᵀQu ≈ ∫ |∇du|² + κ|du|² dx`` (no ½), (6.8)-(6.9).

    ``Q = Dᵀ M⁻¹ (L + K) M⁻¹ D`` (6.9) on Crouzeix-Raviart one-forms, two degrees of freedom
    (parallel ``∥`` and perpendicular ``⊥`` to the edge) per edge:

    * ``L`` the vector Dirichlet (one-form Dirichlet) matrix (6.6):
      ``∫_f ∇η_α·∇η_β = 4A_f (∇φ_a·∇φ_b)(v_α·v_β)`` for CR basis ``η_α = (1 - 2φ_a) v_α``
      (``a`` the corner opposite the edge of ``α``, ``v_α`` its unit direction);
    * ``M`` the diagonal CR mass matrix (6.7): ``A_e / 3`` for both DOFs of edge ``e``;
    * ``D`` the differential (6.10): ``D_{α,j} = ∫_f η_α·dφ_j = (A_f/3) v_α·∇φ_j``;
    * ``K`` the curvature matrix (6.12): ``∫ κ η_α·η_β`` with ``κ = Σ_v κ_v δ_v``, the angle
      defect (6.11) distributed over the faces of ``v`` by tip angle ``θ_v^f / t_v``
      (``t_v`` the angle sum); ``κ_v = 0`` at boundary vertices (§6.3.2).

    Every face is laid out in its own 2-D frame, so ``Q`` depends on the edge lengths only
    (intrinsic, invariant under isometries, e.g. folding a flat mesh along a line of edges).
    The product is evaluated face by face: the rows of ``M⁻¹D`` for a face's three edges touch
    its three vertices and the three opposite vertices across those edges, so each face adds a
    6x6 block ``(M⁻¹D)_fᵀ (L+K)_f (M⁻¹D)_f``.

    Needs an edge-manifold, consistently oriented mesh (raises :class:`DegenerateMeshError`
    otherwise).  Equal to ``igl.curved_hessian_energy``.
    """
    who = "curved_hessian_energy"
    V3, F, _ = _check_mesh(V, F, who=who)
    _, l2, dblA, cot = _face_geometry(V3, F, who=who)
    n, m = len(V3), len(F)
    A = 0.5 * dblA

    # --- edges, orientation signs and the face across each edge
    E, fe = unique_edges(F)
    ne = len(E)
    src = F[:, [1, 2, 0]]
    dst = F[:, [2, 0, 1]]
    sgn = np.where(src < dst, 1.0, -1.0)  # halfedge agrees with the global orientation E[:,0]<E[:,1]
    count = np.bincount(fe.ravel(), minlength=ne)
    if count.max() > 2:
        bad = int(np.flatnonzero(count > 2)[0])
        raise DegenerateMeshError(
            f"{who}: edge {E[bad].tolist()} is shared by more than two faces; the curved Hessian "
            "needs an edge-manifold mesh, so remove the extra faces first."
        )
    # pair the (at most two) corners of each edge
    order = np.argsort(fe.ravel(), kind="stable")
    fe_sorted = fe.ravel()[order]
    first = np.searchsorted(fe_sorted, np.arange(ne), side="left")
    other = np.full(3 * m, -1, dtype=np.int64)
    two = np.flatnonzero(count == 2)
    ca, cb = order[first[two]], order[first[two] + 1]
    other[ca], other[cb] = cb, ca
    interior_pairs = other.reshape(m, 3)
    s_flat = sgn.ravel()
    if two.size and np.any(s_flat[ca] == s_flat[cb]):
        bad = int(two[np.flatnonzero(s_flat[ca] == s_flat[cb])[0]])
        raise DegenerateMeshError(
            f"{who}: the two faces at edge {E[bad].tolist()} are oriented inconsistently; orient "
            "the mesh consistently (e.g. pipeline.geometry.core.topology.orient_consistently) first."
        )

    # --- each face in its own 2-D frame: p0 = 0, p1 on the x axis, p2 in the upper half plane
    x1 = np.sqrt(l2[:, 2])  # |p1 - p0|
    ehat = (V3[F[:, 1]] - V3[F[:, 0]]) / x1[:, None]
    d02 = V3[F[:, 2]] - V3[F[:, 0]]
    p2 = np.stack([np.einsum("fj,fj->f", d02, ehat), dblA / x1], axis=1)
    P = np.zeros((m, 3, 2))
    P[:, 1, 0] = x1
    P[:, 2] = p2
    e2 = P[:, [2, 0, 1]] - P[:, [1, 2, 0]]  # (m,3,2) edge opposite corner i, along the face
    grad = _rot90(e2) / dblA[:, None, None]  # ∇φ_i, (m,3,2)
    vpar = sgn[:, :, None] * e2 / np.sqrt(l2)[:, :, None]
    corner_of = np.repeat(np.arange(3), 2)  # corner opposite the edge of each DOF 2i + dir
    vbas = np.stack([vpar, _rot90(vpar)], axis=2).reshape(m, 6, 2)  # v_α, α = 2i + (0:∥, 1:⊥)
    grad6 = grad[:, corner_of]

    # --- local K (6.12): Σ_c w_c φ_α(p_c) φ_β(p_c) v_α·v_β, w_c = κ_c θ_c / t_c
    theta = np.arctan2(1.0, cot)  # tip angles θ = atan2(|u×w|, u·w), as quantities.corner_angles
    bmask = np.zeros(n, dtype=bool)
    bmask[E[count == 1].ravel()] = True
    kappa = angle_defect(V3, F, angles=theta, boundary_mask=bmask)
    tsum = np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    w = kappa[F] * theta / tsum[F]  # (m,3)
    phi = 1.0 - 2.0 * np.eye(3)[corner_of]  # φ_α at corner c: -1 at the opposite corner, (6,3)
    pp = (phi[:, None, :] * phi[None, :, :]).reshape(36, 3)  # φ_α(p_c) φ_β(p_c)

    # --- M⁻¹ D rows (6.7), (6.10): per face, DOF α, own corner c: (A_f/3) v_α·∇φ_c / M_e
    Me = np.bincount(fe.ravel(), weights=np.repeat(A / 3.0, 3), minlength=ne)
    Dloc = _pair_dots(vbas, grad)  # v_α · ∇φ_c, (m,6,3)
    Dloc *= ((A / 3.0)[:, None] / Me[fe][:, corner_of])[:, :, None]
    # the face across each edge contributes to the same rows: its corners map onto our slots
    # (shared vertices -> our corners, its opposite corner -> slot 3 + i)
    Dfull = np.zeros((m, 6, 6))
    Dfull[:, :, :3] = Dloc
    slot_vert = np.concatenate([F, F], axis=1)  # vertex of each of the 6 slots (placeholder)
    has = interior_pairs >= 0  # (m,3)
    fi, ii = np.nonzero(has)
    oc = interior_pairs[fi, ii]
    g_face, g_corner = oc // 3, oc % 3
    slot_vert[fi, 3 + ii] = F[g_face, g_corner]
    # neighbour's rows for this edge (its DOFs 2*g_corner + dir); orientation is consistent, so
    # its corners g+1, g+2 are our corners i+2, i+1 and its corner g goes to slot 3 + i.
    # Flat 1-D indices; the targets are distinct, so a plain fancy "+=" accumulates correctly.
    tgt, src = [], []
    for d in (0, 1):
        tb = fi * 36 + (2 * ii + d) * 6
        sb = g_face * 18 + (2 * g_corner + d) * 3
        tgt += [tb + 3 + ii, tb + (ii + 2) % 3, tb + (ii + 1) % 3]
        src += [sb + g_corner, sb + (g_corner + 1) % 3, sb + (g_corner + 2) % 3]
    flatD = Dfull.reshape(-1)
    flatD[np.concatenate(tgt)] += Dloc.reshape(-1)[np.concatenate(src)]

    # --- local blocks, in chunks of faces so the (chunk, 6, 6) temporaries stay in cache:
    # (L + K)_f = (4 A_f ∇φ_a·∇φ_b + Σ_c w_c φ_α(p_c) φ_β(p_c)) v_α·v_β  (6.6), (6.12)
    # Q_f = (M⁻¹D)_fᵀ (L + K)_f (M⁻¹D)_f
    Qf = np.empty((m, 6, 6))
    path = ["einsum_path", (0, 1), (0, 1)]
    for s0 in range(0, m, _CHUNK):
        sl = slice(s0, min(m, s0 + _CHUNK))
        LK = _pair_dots(grad6[sl], grad6[sl])
        LK *= (4.0 * A[sl])[:, None, None]
        LK += (w[sl] @ pp.T).reshape(-1, 6, 6)
        LK *= _pair_dots(vbas[sl], vbas[sl])
        D = Dfull[sl]
        Qf[sl] = np.einsum("fai,fab,fbj->fij", D, LK, D, optimize=path)
    # Q_f is symmetric: scatter its upper triangle (diagonal halved) into T, then Q = T + Tᵀ
    # (exactly symmetric, and 21 instead of 36 triplets per face)
    ia, ib = np.triu_indices(6)
    vals = Qf.reshape(m, 36)[:, ia * 6 + ib]
    vals[:, ia == ib] *= 0.5
    idt = np.int32 if n < 2**31 - 1 else np.int64
    sv = slot_vert.astype(idt)
    T = _csr(sv[:, ia], sv[:, ib], vals, (n, n))
    return (T + T.T).tocsr()
