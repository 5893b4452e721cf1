"""Flattening of disk-shaped pieces: Boundary First Flattening, LSCM, overlap tests, cutting helpers.

Boundary First Flattening (Sawhney & Crane 2017) with zero boundary scale factors ``u_B = 0``:

* ``A`` = positive semidefinite cotan Laplacian (``-cotan_laplacian``), ``K`` interior angle defects,
  ``k = π − Σθ`` at boundary vertices (geodesic curvature).
* Yamabe/Cherrier with Dirichlet data ``u_B = 0``:  ``A_II u_I = −K_I``, ``h = −A_BI u_I``,
  target boundary curvature ``k̃ = k − h``.  Per disk ``Σ k̃ = Σ k + Σ K_I = 2π`` (discrete
  Gauss–Bonnet), checked by :func:`bff_flatten` through ``info["turning"]``.
* Boundary curve: tangent angle of edge ``i`` (from loop vertex ``i`` to ``i+1``) is
  ``φ_i = Σ_{j≤i} k̃_j`` (accumulated at the *start* vertex of the edge), target lengths
  ``l*_i = exp((u_i + u_{i+1})/2) l_i = l_i``.
* Closest closed curve in the ``1/l``-weighted norm, solved jointly over all pieces: the two copies
  of a glued (cut) edge share ONE length variable ``s_g`` (weight ``Σ 1/l_i`` over the copies), so
  glued edges get bit-identical target lengths even when they lie in different pieces:
  ``s = s* − W⁻¹Cᵀ(C W⁻¹ Cᵀ)⁻¹ C s*``, ``C`` = the 2×(groups) tangent sums of each piece.
* Interior: harmonic extension of both coordinates with the exact boundary (``A_II x_I = −A_IB x_B``).
  One sparse LU of ``A_II`` serves the Yamabe solve and both extensions.

True lengths: nothing is rescaled. On an intrinsically flat piece (``K_I = 0``) ``u = 0``, ``k̃ = k``,
the curve closes with the 3-D lengths and harmonic extension reproduces the isometric layout exactly.

LSCM (:func:`lscm_flatten`): conformal energy ``½ xᵀ blkdiag(A, A) x − Area(x)`` with one boundary
edge per piece pinned, then the least-squares scale to the 3-D edge lengths (a baseline).

Overlap (:func:`piece_overlap`): flipped triangles (signed UV area ≤ 0) and global self-overlap of
the outline: the outline is noded with shapely, the faces of the arrangement get their winding
number, and the area covered twice or more is ``Σ area · max(w − 1, 0)``.

Helpers to change the cut: :func:`split_vertices` duplicates vertices along marked edges,
:func:`split_piece` splits a piece in two along an extra cut between two witness faces.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from pipeline.geometry.core.topology import (boundary_loops, connected_components, graph_components, halfedges,
                                             unique_edges)
from pipeline.geometry.operators.laplacian import cotan_laplacian
from pipeline.geometry.core.quantities import corner_angles

__all__ = [
    "PieceLayout", "piece_layout", "bff_flatten", "lscm_flatten", "piece_overlap", "split_vertices",
    "split_piece", "compact", "triangle_stretch", "glue_mismatch", "clamp_turning", "signed_uv_areas",
    "faces_containing",
]


# ---------------------------------------------------------------------------------------------
# topology of a cut mesh
# ---------------------------------------------------------------------------------------------


@dataclass
class PieceLayout:
    """Pieces of a cut mesh and their boundary loops, with the glued-edge groups.

    ``piece`` (m,) face -> piece; ``loops[p]`` the ordered boundary loop of piece ``p`` (surface on
    the left); ``bedges`` (nb,2) directed boundary edges, piece by piece in loop order
    (``offsets[p]:offsets[p+1]``); ``bpiece`` (nb,); ``group`` (nb,) glue-group id (the two copies of
    a cut edge share one id, every other edge its own); ``partner`` (nb,) row of the other copy or −1.
    """

    piece: np.ndarray
    loops: list
    bedges: np.ndarray
    offsets: np.ndarray
    bpiece: np.ndarray
    group: np.ndarray
    partner: np.ndarray
    n_pieces: int = 0
    info: dict = field(default_factory=dict)


def piece_layout(F, n: int, source=None) -> PieceLayout:
    """Pieces, loops and glue groups of a cut mesh ``F`` (``n`` vertices); ``source`` (n,) maps each
    vertex to the uncut vertex it copies (None: no glued edges). Raises ValueError unless every piece
    has exactly one boundary loop."""
    F = np.asarray(F, dtype=np.int64)
    count, vlab, flab = connected_components(F, n)
    loops = boundary_loops(F)
    by_piece: list = [None] * count
    for L in loops:
        p = int(vlab[L[0]])
        if by_piece[p] is not None:
            raise ValueError(f"piece {p} has more than one boundary loop: it is not a topological disk")
        by_piece[p] = L
    missing = [p for p in range(count) if by_piece[p] is None]
    if missing:
        raise ValueError(f"piece {missing[0]} has no boundary (closed surface): cut it to a disk first")
    sizes = np.array([len(L) for L in by_piece], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    a = np.concatenate(by_piece) if count else np.zeros(0, np.int64)
    b = np.concatenate([np.roll(L, -1) for L in by_piece]) if count else np.zeros(0, np.int64)
    bedges = np.stack([a, b], axis=1)
    bpiece = np.repeat(np.arange(count), sizes)
    src = np.arange(n) if source is None else np.asarray(source, dtype=np.int64)
    sa, sb = src[a], src[b]
    key = np.minimum(sa, sb) * (int(src.max()) + 1 if len(src) else 1) + np.maximum(sa, sb)
    _, group, cnt = np.unique(key, return_inverse=True, return_counts=True)
    group = group.ravel()
    partner = np.full(len(a), -1, dtype=np.int64)
    order = np.argsort(group, kind="stable")
    gs = group[order]
    same = np.flatnonzero((gs[1:] == gs[:-1]) & (cnt[gs[1:]] == 2))
    partner[order[same]] = order[same + 1]
    partner[order[same + 1]] = order[same]
    if source is None:
        group = np.arange(len(a))
        partner[:] = -1
    else:
        # groups of more than two copies (should not happen) are not glued
        lone = cnt[group] != 2
        if lone.any():
            group = group.copy()
            group[lone] = group.max() + 1 + np.arange(lone.sum())
            _, group = np.unique(group, return_inverse=True)
    return PieceLayout(piece=flab, loops=by_piece, bedges=bedges, offsets=offsets, bpiece=bpiece,
                       group=np.asarray(group, dtype=np.int64), partner=partner, n_pieces=count)


def interior_corner_pairs(fe: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two face corners (flat index face·3 + corner, the corner opposite the edge) of every edge
    used by exactly two faces, from ``fe`` (m,3) = unique-edge id of each corner's opposite edge:
    ``(c0, c1, edge)``."""
    flat = fe.ravel()
    order = np.argsort(flat, kind="stable")
    fs = flat[order]
    first = np.flatnonzero(np.r_[True, fs[1:] != fs[:-1]])
    cnt = np.diff(np.r_[first, len(fs)])
    two = first[cnt == 2]
    return order[two], order[two + 1], fs[two]


def split_vertices(F, cut_edges_mask: np.ndarray, E=None, fe=None) -> tuple[np.ndarray, np.ndarray]:
    """Duplicate vertices along the unique edges marked in ``cut_edges_mask`` (over ``unique_edges(F)``).

    Corner-based: two corners of a vertex stay one vertex when their faces share a non-cut edge
    through it. Returns ``(F_new, parent)`` with ``parent[v_new]`` the old vertex. New vertices are
    numbered by (old vertex, first corner), so the result is deterministic. Non-manifold (bowtie)
    vertices are split into their fans as a side effect.
    """
    F = np.asarray(F, dtype=np.int64)
    m = len(F)
    if E is None or fe is None:
        E, fe = unique_edges(F)
    c0, c1, edge = interior_corner_pairs(fe)
    keep = ~np.asarray(cut_edges_mask, dtype=bool)[edge]
    c0, c1 = c0[keep], c1[keep]                              # flat corner indices (face*3 + corner)
    f0, i0 = np.divmod(c0, 3)
    f1, i1 = np.divmod(c1, 3)
    s0, d0 = 3 * f0 + (i0 + 1) % 3, 3 * f0 + (i0 + 2) % 3
    s1, d1 = 3 * f1 + (i1 + 1) % 3, 3 * f1 + (i1 + 2) % 3
    Fr = F.ravel()
    # consistent orientation: s0 == d1 and d0 == s1 as vertices; otherwise pair equal vertices
    same_dir = Fr[s0] == Fr[s1]
    a0, a1 = s0, np.where(same_dir, s1, d1)
    b0, b1 = d0, np.where(same_dir, d1, s1)
    rows = np.concatenate([a0, b0])
    cols = np.concatenate([a1, b1])
    _, lab = graph_components(3 * m, np.stack([rows, cols], axis=1))
    # deterministic numbering: by (old vertex, smallest corner)
    nlab = lab.max() + 1 if len(lab) else 0
    minc = np.full(nlab, 3 * m, dtype=np.int64)
    np.minimum.at(minc, lab, np.arange(3 * m))
    parent_of_lab = Fr[minc]
    rank = np.lexsort((minc, parent_of_lab))
    newid = np.empty(nlab, dtype=np.int64)
    newid[rank] = np.arange(nlab)
    return newid[lab].reshape(m, 3), parent_of_lab[rank]


def compact(F, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices: returns ``(F_new, kept_old_indices)``."""
    used = np.zeros(n, dtype=bool)
    used[np.asarray(F).ravel()] = True
    kept = np.flatnonzero(used)
    remap = np.full(n, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return remap[F], kept


# ---------------------------------------------------------------------------------------------
# BFF
# ---------------------------------------------------------------------------------------------


def _interior_split(A, interior):
    I = np.flatnonzero(interior)
    B = np.flatnonzero(~interior)
    A = A.tocsr()
    return I, B, A[I][:, I].tocsc(), A[I][:, B].tocsc()


def clamp_turning(ktil, loops, lo: float, spread: int = 3, iterations: int = 50) -> tuple[np.ndarray, int]:
    """Raise target curvatures below ``lo`` (scalar or per vertex) to it and take the excess from the ``spread`` loop
    neighbours on each side (equal shares), so every piece keeps Σk̃ = 2π. A boundary vertex whose
    turning is below −π has an interior angle above 2π in the plane: its two edges cross (typically
    at the tip of a slit through a saddle vertex). Returns (k̃, vertices clamped)."""
    ktil = ktil.copy()
    clamped = set()
    lo_all = np.broadcast_to(np.asarray(lo, dtype=np.float64), ktil.shape)
    for L in loops:
        k = ktil[L]
        lo = lo_all[L]
        m = len(L)
        if m < 2 * spread + 2:
            continue
        for _ in range(iterations):
            bad = np.flatnonzero(k < lo - 1e-12)
            if len(bad) == 0:
                break
            for i in bad.tolist():
                e = lo[i] - k[i]
                k[i] = lo[i]
                nb = [(i + d) % m for d in range(-spread, spread + 1) if d != 0]
                k[nb] -= e / len(nb)
                clamped.add(int(L[i]))
        ktil[L] = k
    return ktil, len(clamped)


def bff_flatten(V, F, source=None, layout: PieceLayout | None = None,
                min_turning=None, fixed_lengths=None) -> tuple[np.ndarray, dict]:
    """Boundary First Flattening of every disk piece of the cut mesh ``(V, F)`` (see module docstring).

    ``source`` (n,) maps cut vertices to uncut ones (glued edges share a length), or None.
    Returns ``(uv (n,2), info)``; ``info`` has ``u`` (n,) log scale factors (0 on the boundary),
    ``k_target`` (n,) target boundary curvature (0 inside), ``turning`` (pieces,) Σk̃ per piece,
    ``lengths`` (nb,) final boundary lengths, ``closure`` the largest closure residual relative to
    the piece perimeter, ``layout`` the :class:`PieceLayout`, ``clamped`` the number of boundary
    vertices whose target curvature was raised to ``min_turning`` (see :func:`clamp_turning`; None:
    never — the pure zero-scale-factor BFF), ``k_target_raw`` the target curvature before clamping,
    ``closure_pieces`` (pieces,) each piece's closure residual relative to its perimeter.

    ``fixed_lengths`` (nb,) over the layout's boundary rows: a finite value is the length that edge
    must have (its partner lies in a piece that is not re-flattened), NaN leaves it free; the closure
    projection then moves the free lengths only (see :func:`_closest_closed_lengths`).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    lay = piece_layout(F, n, source) if layout is None else layout
    A = (-cotan_laplacian(V, F)).tocsr()
    interior = np.ones(n, dtype=bool)
    interior[lay.bedges[:, 0]] = False
    I, B, AII, AIB = _interior_split(A, interior)
    theta = corner_angles(V, F)
    asum = np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    K = np.where(interior, 2 * np.pi - asum, 0.0)
    u = np.zeros(n)
    solve = spla.splu(AII).solve if len(I) else None
    if len(I):
        u[I] = solve(-K[I])
    h = np.zeros(n)
    h[B] = -(A[B][:, I] @ u[I]) if len(I) else 0.0
    ktil = np.zeros(n)
    ktil[B] = (np.pi - asum[B]) - h[B]

    clamped = 0
    k_raw = ktil
    if min_turning is not None:
        ktil, clamped = clamp_turning(ktil, lay.loops, min_turning)
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    l = np.linalg.norm(V[b] - V[a], axis=1)
    lstar = l * np.exp(0.5 * (u[a] + u[b]))       # = l with u_B = 0 (kept for clarity)
    phi = np.empty(len(a))
    turning = np.empty(lay.n_pieces)
    for p in range(lay.n_pieces):
        s = slice(lay.offsets[p], lay.offsets[p + 1])
        c = np.cumsum(ktil[a[s]])
        phi[s] = c
        turning[p] = c[-1]
    T = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    lt = _closest_closed_lengths(lstar, l, T, lay, fixed_lengths)
    X = np.zeros((n, 2))
    closure_p = np.zeros(lay.n_pieces)
    for p in range(lay.n_pieces):
        s = slice(lay.offsets[p], lay.offsets[p + 1])
        steps = lt[s, None] * T[s]
        pts = np.cumsum(steps, axis=0)
        X[a[s][1:]] = pts[:-1]
        X[a[s][0]] = 0.0
        closure_p[p] = float(np.linalg.norm(pts[-1]) / max(lt[s].sum(), 1e-300))
    closure = float(closure_p.max()) if lay.n_pieces else 0.0
    if len(I):
        rhs = -(AIB @ X[B])
        X[I, 0] = solve(rhs[:, 0])
        X[I, 1] = solve(rhs[:, 1])
    return X, {"u": u, "k_target": ktil, "turning": turning, "lengths": lt, "closure": closure,
               "closure_pieces": closure_p, "layout": lay, "clamped": clamped,
               "k_target_raw": k_raw}


def _closest_closed_lengths(lstar, l, T, lay: PieceLayout, fixed=None) -> np.ndarray:
    """Lengths closest to ``lstar`` in the 1/l-weighted norm such that every piece's curve closes;
    edges in one glue group share one variable.

    ``s = s* − W⁻¹Cᵀ(C W⁻¹ Cᵀ)⁻¹ C s*`` (the closure projection of BFF). A group with a ``fixed``
    length (finite entry) starts at that value and gets ``W⁻¹ = 0``: it is a constant of the
    constraint ``C_free s_free = −C_fixed s_fixed`` and the projection moves the free groups only."""
    g = lay.group
    ng = int(g.max()) + 1 if len(g) else 0
    w = np.bincount(g, weights=1.0 / l, minlength=ng)                 # Σ 1/l_i per group
    sstar = np.bincount(g, weights=lstar / l, minlength=ng) / w       # weighted mean target
    winv = 1.0 / w
    if fixed is not None:
        fx = np.isfinite(fixed)
        sstar[g[fx]] = fixed[fx]
        winv[g[fx]] = 0.0
    P = lay.n_pieces
    rows = np.concatenate([2 * lay.bpiece, 2 * lay.bpiece + 1])
    cols = np.concatenate([g, g])
    C = sp.coo_matrix((np.concatenate([T[:, 0], T[:, 1]]), (rows, cols)), shape=(2 * P, ng)).tocsr()
    Winv = sp.diags(winv)
    S = C @ Winv @ C.T
    # S can be singular: the two copies of a glued edge can cancel in a piece's closure (a cylinder cut
    # along a generator closes in x whatever the shared length). A tiny shift makes it invertible; the
    # null space of S is that of Cᵀ, so whatever λ picks up there never reaches s = s* − W⁻¹Cᵀλ.
    eps = 1e-13 * max(float(abs(S.diagonal()).max()), 1e-300)
    if P <= 500:
        import scipy.linalg as sla

        lu = sla.lu_factor(S.toarray() + eps * np.eye(2 * P), check_finite=False)
        solve = lambda r: sla.lu_solve(lu, r, check_finite=False)  # noqa: E731
    else:
        solve = spla.splu((S + eps * sp.identity(2 * P)).tocsc()).solve
    s = sstar.copy()
    for _ in range(2):   # second pass against round-off
        s = s - (Winv @ (C.T @ solve(C @ s)))
    return s[g]


# ---------------------------------------------------------------------------------------------
# LSCM
# ---------------------------------------------------------------------------------------------


def lscm_flatten(V, F, source=None, layout: PieceLayout | None = None) -> tuple[np.ndarray, dict]:
    """Least-squares conformal map of every piece: minimise ``½ xᵀ blkdiag(A,A) x − Area(x)`` with the
    first boundary edge of each piece pinned at (0,0)–(l,0), then each piece scaled by the factor that
    best matches its 3-D edge lengths (least squares). Returns ``(uv, info)`` (``info["layout"]``)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    lay = piece_layout(F, n, source) if layout is None else layout
    A = (-cotan_laplacian(V, F)).tocsr()
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    # Area = ½ Σ (u_a v_b − u_b v_a) over boundary edges, as a symmetric form on x = [u; v]
    r = np.concatenate([a, n + b, b, n + a])
    c = np.concatenate([n + b, a, n + a, b])
    vals = np.concatenate([np.full(len(a), 0.25), np.full(len(a), 0.25),
                           np.full(len(a), -0.25), np.full(len(a), -0.25)])
    Qa = sp.coo_matrix((vals, (r, c)), shape=(2 * n, 2 * n))
    Q = (0.5 * sp.block_diag([A, A]) - Qa).tocsr()
    pins, pos = [], []
    for p in range(lay.n_pieces):
        L = lay.loops[p]
        pins += [L[0], L[1]]
        pos += [(0.0, 0.0), (float(np.linalg.norm(V[L[1]] - V[L[0]])), 0.0)]
    pins = np.asarray(pins, dtype=np.int64)
    pos = np.asarray(pos)
    fixed = np.concatenate([pins, pins + n])
    xfix = np.concatenate([pos[:, 0], pos[:, 1]])
    free = np.ones(2 * n, dtype=bool)
    free[fixed] = False
    fi = np.flatnonzero(free)
    x = np.zeros(2 * n)
    x[fixed] = xfix
    Qff = Q[fi][:, fi].tocsc()
    x[fi] = spla.splu(Qff).solve(-(Q[fi][:, fixed] @ xfix))
    uv = np.stack([x[:n], x[n:]], axis=1)
    # per piece, the scale that best matches the 3-D edge lengths (a conformal map is only defined up
    # to a similarity; the pinned edge alone would make the scale depend on one triangle)
    E, _ = unique_edges(F)
    l3 = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    l2 = np.linalg.norm(uv[E[:, 1]] - uv[E[:, 0]], axis=1)
    vpiece = np.zeros(n, dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(lay.piece, 3)
    ep = vpiece[E[:, 0]]
    scale = (np.bincount(ep, weights=l3 * l2, minlength=lay.n_pieces)
             / np.maximum(np.bincount(ep, weights=l2 * l2, minlength=lay.n_pieces), 1e-300))
    return uv * scale[vpiece][:, None], {"layout": lay}


# ---------------------------------------------------------------------------------------------
# distortion and overlap
# ---------------------------------------------------------------------------------------------


def signed_uv_areas(uv, F) -> np.ndarray:
    """Signed area of each triangle in the plane (positive = counter-clockwise)."""
    p0, p1, p2 = uv[F[:, 0]], uv[F[:, 1]], uv[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def triangle_stretch(V, F, uv) -> tuple[np.ndarray, np.ndarray]:
    """Singular values ``(σ1, σ2)``, σ1 ≥ σ2, of the linear map ``J = Q P⁻¹`` from each 3-D triangle
    (edge matrix ``P`` in a local orthonormal frame, upper triangular) to its UV image (edge matrix
    ``Q``), in closed form: ``σ1² = (‖J‖²_F + √(‖J‖⁴_F − 4 det(J)²)) / 2`` and ``σ2 = |det J| / σ1``
    (no cancellation for thin images)."""
    x0, x1, x2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = x1 - x0, x2 - x0
    p00 = np.linalg.norm(e1, axis=1)                               # P = [[p00, p01], [0, p11]]
    p01 = np.einsum("ij,ij->i", e2, e1) / p00
    p11 = np.sqrt(np.maximum(np.einsum("ij,ij->i", e2, e2) - p01 ** 2, 0.0))
    q1, q2 = uv[F[:, 1]] - uv[F[:, 0]], uv[F[:, 2]] - uv[F[:, 0]]
    # J = Q P⁻¹ with P⁻¹ = [[1/p00, −p01/(p00 p11)], [0, 1/p11]]
    c0 = q1 / p00[:, None]
    c1 = (q2 - q1 * (p01 / p00)[:, None]) / p11[:, None]
    fro = np.einsum("ij,ij->i", c0, c0) + np.einsum("ij,ij->i", c1, c1)
    det = c0[:, 0] * c1[:, 1] - c0[:, 1] * c1[:, 0]
    root = np.sqrt(np.maximum(fro * fro - 4 * det * det, 0.0))
    s1 = np.sqrt(0.5 * (fro + root))
    s2 = np.abs(det) / np.maximum(s1, 1e-300)
    return s1, s2


def glue_mismatch(uv, lay: PieceLayout) -> np.ndarray:
    """Relative length mismatch |l_a − l_b| / max(l_a, l_b) of every glued pair (one value per pair)."""
    rows = np.flatnonzero(lay.partner > np.arange(len(lay.partner)))
    if len(rows) == 0:
        return np.zeros(0)
    e = lay.bedges
    la = np.linalg.norm(uv[e[rows, 1]] - uv[e[rows, 0]], axis=1)
    q = lay.partner[rows]
    lb = np.linalg.norm(uv[e[q, 1]] - uv[e[q, 0]], axis=1)
    return np.abs(la - lb) / np.maximum(np.maximum(la, lb), 1e-300)


def _winding_numbers(points: np.ndarray, ring: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Winding number of the closed polyline ``ring`` (k,2) around each point (q,2): signed crossings
    of the rightward ray from the point, +1 for an edge going up with the point on its left, −1 for
    one going down with the point on its right (no trigonometry; points in chunks to bound memory)."""
    p0 = ring
    p1 = np.roll(ring, -1, axis=0)
    out = np.zeros(len(points), dtype=np.int64)
    for s in range(0, len(points), chunk):
        q = points[s:s + chunk]
        qx, qy = q[:, 0:1], q[:, 1:2]
        side = (p1[None, :, 0] - p0[None, :, 0]) * (qy - p0[None, :, 1]) - (qx - p0[None, :, 0]) * (p1[None, :, 1] - p0[None, :, 1])
        up = (p0[None, :, 1] <= qy) & (p1[None, :, 1] > qy) & (side > 0)
        down = (p0[None, :, 1] > qy) & (p1[None, :, 1] <= qy) & (side < 0)
        out[s:s + chunk] = up.sum(axis=1) - down.sum(axis=1)
    return out


def piece_overlap(uv, F, loop, area_tol: float = 1e-12) -> dict:
    """Overlap test of one flattened piece (``F`` its faces, ``loop`` its boundary loop).

    Returns ``flipped`` (indices into F of triangles with signed area ≤ area_tol·total),
    ``overlap_area`` (area covered at least twice, from the winding numbers of the noded outline;
    arrangement faces under 1e-10 of the piece area — round-off between touching edges — are ignored),
    ``area`` (Σ|triangle areas|) and ``witness`` (q,2) points inside multiply covered regions.
    """
    import shapely
    from shapely.geometry import LineString
    from shapely.ops import polygonize

    sa = signed_uv_areas(uv, F)
    total = float(np.abs(sa).sum())
    flipped = np.flatnonzero(sa <= area_tol * total / max(len(F), 1))
    ring = uv[loop]
    out = {"flipped": flipped, "overlap_area": 0.0, "area": total, "witness": np.zeros((0, 2))}
    closed = np.vstack([ring, ring[:1]])
    line = LineString(closed)
    if line.is_simple:
        return out
    diag = float(np.linalg.norm(ring.max(axis=0) - ring.min(axis=0))) or 1.0
    noded = None
    for grid in (0.0, 1e-10, 1e-8, 1e-6):   # snap to a grid when GEOS noding does not converge
        try:
            g = line if grid == 0.0 else shapely.set_precision(line, grid * diag)
            noded = shapely.node(g)
            break
        except shapely.errors.GEOSException:
            continue
    if noded is None:
        raise RuntimeError("piece_overlap: the outline could not be noded, even snapped to 1e-6 of its size")
    faces = list(polygonize(noded.geoms if hasattr(noded, "geoms") else [noded]))
    if not faces:
        return out
    areas = np.array([f.area for f in faces])
    keep = np.flatnonzero(areas > 1e-10 * total)     # ignore round-off slivers of touching edges
    if len(keep) == 0:
        return out
    areas = areas[keep]
    reps = np.array([[faces[i].point_on_surface().x, faces[i].point_on_surface().y] for i in keep])
    w = _winding_numbers(reps, ring)
    excess = np.maximum(w - 1, 0)
    big = excess > 0
    out["overlap_area"] = float((areas * excess)[big].sum())
    out["witness"] = reps[big][np.argsort(-areas[big])]
    return out


def faces_containing(uv, F, point, eps: float = 1e-12) -> np.ndarray:
    """Indices of the triangles (in the plane) that contain ``point``."""
    p0, p1, p2 = uv[F[:, 0]], uv[F[:, 1]], uv[F[:, 2]]

    def cross(o, a, q):
        return (a[:, 0] - o[:, 0]) * (q[1] - o[:, 1]) - (a[:, 1] - o[:, 1]) * (q[0] - o[:, 0])

    c0, c1, c2 = cross(p0, p1, point), cross(p1, p2, point), cross(p2, p0, point)
    s = signed_uv_areas(uv, F)
    sg = np.sign(s)[:, None]
    ok = (np.stack([c0, c1, c2], axis=1) * sg >= -eps * np.abs(s)[:, None]).all(axis=1)
    return np.flatnonzero(ok)


# ---------------------------------------------------------------------------------------------
# splitting a piece
# ---------------------------------------------------------------------------------------------


def _dual_graph(V, F, faces):
    """Face adjacency (over interior edges) of the sub-mesh ``faces``, weighted by centroid distance."""
    Fs = F[faces]
    E, fe = unique_edges(Fs)
    c0, c1, _ = interior_corner_pairs(fe)
    g0, g1 = c0 // 3, c1 // 3
    cen = V[Fs].mean(axis=1)
    w = np.linalg.norm(cen[g0] - cen[g1], axis=1) + 1e-300
    k = len(faces)
    G = sp.coo_matrix((np.r_[w, w], (np.r_[g0, g1], np.r_[g1, g0])), shape=(k, k)).tocsr()
    return G


def _is_disk(F_part) -> bool:
    """Whether the faces form one topological disk (pinched vertices counted as separate): connected,
    Euler characteristic V − E + F = 1 and one boundary loop."""
    Fc, _ = compact(F_part, int(F_part.max()) + 1)
    n = int(Fc.max()) + 1
    E, fe = unique_edges(Fc)
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    hs, _ = halfedges(Fc)
    out = np.bincount(hs.ravel()[cnt[fe.ravel()] == 1], minlength=n)
    if out.max(initial=0) > 1:      # a pinch: separate it and count again
        Fc, _ = split_vertices(Fc, np.zeros(len(E), dtype=bool), E, fe)
        n = int(Fc.max()) + 1
        E, fe = unique_edges(Fc)
    if n - len(E) + len(Fc) != 1:
        return False
    count, _, _ = connected_components(Fc, n)
    if count != 1:
        return False
    return len(boundary_loops(Fc)) == 1


def split_piece(V, F, piece_faces, seeds, min_faces: int = 20, graph=None) -> np.ndarray | None:
    """Split the piece made of ``piece_faces`` (indices into F) into two topological disks separating
    the two seed faces: the parts are level sets ``D1 − D0 < t`` of the dual-graph distances from the
    seeds (3-D centroid metric); ``t = 0`` is the geodesic Voronoi split, other thresholds in
    ``(−d, d)`` (d the seeds' distance) are tried, most balanced first, when a part would be smaller
    than ``min_faces`` or not a disk. Stray components of a part go to the other part.

    Returns a boolean mask over ``piece_faces`` (True: the part of the second seed), or None.
    ``graph``: the dual graph of ``piece_faces`` (:func:`_dual_graph`) when the caller has it.
    """
    piece_faces = np.asarray(piece_faces)
    order = np.argsort(piece_faces, kind="stable")
    s0, s1 = (int(order[np.searchsorted(piece_faces, int(f), sorter=order)]) for f in seeds)
    if s0 == s1:
        return None
    G = _dual_graph(V, F, piece_faces) if graph is None else graph
    D = csgraph.dijkstra(G, directed=False, indices=[s0, s1])
    diff = D[1] - D[0]
    d = D[0, s1]
    if not np.isfinite(d):
        return None
    Fp = F[piece_faces]
    ts = np.linspace(-0.95 * d, 0.95 * d, 39)
    # candidate thresholds, most balanced first (t = 0 wins ties)
    sizes = np.array([(diff < t).sum() for t in ts])
    order = np.lexsort((np.abs(ts), np.abs(sizes - len(piece_faces) / 2)))
    tried = set()
    for t in ts[order]:
        side = _clean_sides(G, diff < t, s0, s1)
        if side is None:
            continue
        key = side.tobytes()
        if key in tried:
            continue
        tried.add(key)
        if min(side.sum(), (~side).sum()) < min_faces:
            continue
        if _is_disk(Fp[side]) and _is_disk(Fp[~side]):
            return side
    return None


def _clean_sides(G, side, s0, s1):
    """Keep, for each part, the component holding its seed; the rest goes to the other part
    (components of the dual graph restricted to the part: its edges with both ends inside)."""
    side = side.copy()
    if side[s0] or not side[s1]:
        return None
    Gc = G.tocoo()
    r, c, n = Gc.row, Gc.col, G.shape[0]
    for _ in range(4):
        changed = False
        for val, seed in ((False, s0), (True, s1)):
            sel = side == val
            if not sel.any():
                return None
            keep = sel[r] & sel[c]
            _, lab = graph_components(n, np.stack([r[keep], c[keep]], axis=1))
            inside = lab[sel]
            if inside.min() != inside.max():
                main = lab[seed] if sel[seed] else np.bincount(inside).argmax()
                side[sel & (lab != main)] = not val
                changed = True
        if not changed:
            return side
    return side
