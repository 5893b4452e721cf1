"""The Hessian energies (thesis chapter 6): the flat Hessian energy in mixed FEM (§6.1.2) and the
curved Hessian energy on Crouzeix-Raviart one-forms (§6.2-6.3).

Same conventions as :mod:`.laplacian`: ``scipy.sparse.csr_matrix`` (float64) results, ``E(u) = uᵀ Q u``
with no factor ½, assembly vectorised over faces, :class:`pipeline.errors.DegenerateMeshError` for
zero-area faces or unreferenced vertices; :func:`curved_hessian_energy` additionally needs an
edge-manifold, consistently oriented mesh.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pipeline.errors import DegenerateMeshError
from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.core.topology import boundary_vertex_mask, unique_edges
from pipeline.geometry.operators.laplacian import (checked_mesh, face_geometry, lumped_mass_from_geometry,
                                                   sparse_from_triplets, symmetric_part)

__all__ = ["hessian_energy", "curved_hessian_energy"]

#: faces per chunk when building per-face 6x6 blocks (keeps temporaries cache-sized)
_CHUNK = 32768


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
    V3, F, dim = checked_mesh(V, F, who=who)
    e, l2, dblA, cot = face_geometry(V3, F, who=who)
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
    w_int = 1.0 / lumped_mass_from_geometry(F, l2, dblA, cot, n, mass)[interior]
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
    H = sparse_from_triplets(Hrows, Hcols, Hvals, (m, dim * nI))
    S = (H @ sp.diags(np.tile(w_int, dim)) @ H.T).tocsr()
    rows = np.repeat(np.arange(m), 3)
    Q = None
    for a in range(dim):
        Ga = sparse_from_triplets(rows, F.ravel(), g[:, :, a].ravel(), (m, n))
        term = Ga.T @ (S @ Ga)
        Q = term if Q is None else Q + term
    return symmetric_part(Q.tocsr())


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
    V3, F, _ = checked_mesh(V, F, who=who)
    _, l2, dblA, cot = face_geometry(V3, F, who=who)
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
    T = sparse_from_triplets(sv[:, ia], sv[:, ib], vals, (n, n))
    return (T + T.T).tocsr()
