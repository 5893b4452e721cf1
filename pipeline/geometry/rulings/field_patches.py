"""Developable regions and the level sets of a ruling-aligned scalar field: the strips stage's ``field`` rulings.

Instead of tracing rulings one by one, the mesh is split into regions on which its ruling field is
smooth, and on each region a scalar field ``s`` is solved whose level sets run along the rulings; the
straight parts of evenly spaced level sets are the region's rulings, ordered by ``s`` (so they never
cross) and running boundary to boundary.

* :func:`shape_operator_rulings` — the ruling line field: per face the shape operator fitted to the
  vertex normals, averaged over face rings, its direction of the smaller |principal curvature|;
* :func:`ruling_regions` — faces joined across edges that are no crease (|dihedral| > ``crease``), no
  seam (both end vertices of angle defect |K| > ``defect``, where it stands out of its two-ring:
  :func:`~pipeline.geometry.rulings.tracing.concentrated_defect`) and no jump of the ruling line field (more
  than ``jump``); near-planar faces (the normal turning less than ``planar_spread`` across a face:
  largest |κ| times the mean edge length) form regions of their own.  Regions smaller than
  ``min_area`` join the neighbour they share most edges with.
* :func:`oriented_rulings` — the line field made a vector field per region (a spanning tree of the
  region's face graph, signs multiplied down it by pointer jumping); edges where the oriented field
  still flips (a field singularity) split the region.  Planar regions take the direction of their
  largest extent (a plane can take any ruling direction).
* :func:`ruling_aligned_field` — per region (vertices on region boundaries are copied per region),
  ``s`` minimising ``Σ_f A_f [ (r_f · ∇s)² + ε |∇s − λ_f t_f|² ]`` with ``t_f = N_f × r_f`` the
  transverse unit direction: the first term makes ``s`` constant along the rulings (dev2PQ's
  ``(∇s·r)²``), the second (weight ``ε``) fixes the scale (``|∇s| ≈ λ``, so ``s`` is roughly the
  distance across the rulings) and the monotone order; ``λ_f`` (1 at first) is re-estimated from the
  solution (rulings may fan out, as on a cone).  One sparse SPD factorisation for all regions.
* :func:`level_set_curves` — marching triangles for the levels ``c_k`` of each region (spacing
  ``spacing``), joined into curves through their edge crossings, each in curve order.
* :func:`field_patches` — each curve cut into pieces within ``straightness`` of their chords
  (Douglas–Peucker splits, :func:`straight_pieces`), straightened to the chords; pieces linked level to
  level (:func:`link_pieces`), the chains turned towards planar strips and split where a strip twists
  more than ``max_strip_twist`` or leaves the mesh; runs of at least ``min_rulings`` are patches (a
  :class:`~pipeline.geometry.rulings.traced_strips.TracedStrips`, so the strips tables and the milling
  stage read them like traced patches).  A face of the region is covered by the nearest of the quads
  of the strips its level value falls in (one per patch of the region) when its centroid lies within
  half a spacing of it (as traced faces are).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from pipeline.geometry.core.quantities import cross, face_areas


@dataclass(frozen=True)
class FieldSettings:
    """Settings of :func:`field_patches` (angles in radians, lengths in mesh units; None: derived from the
    mean edge length ``h``): ``spacing`` (None: ``h``), ``straightness`` (relative chord deviation),
    ``min_length`` (None: 2 spacings), ``crease``, ``jump``, ``defect``, ``planar_spread`` (None: half the
    flat-edge tolerance), ``min_area`` (None: 4 spacing²), ``smoothing`` (face-ring rounds of averaging
    the field's tensor), ``epsilon``, ``max_strip_twist``, ``max_deviation`` (largest distance of a strip
    from the mesh as a share of its bounding-box diagonal; None: a quarter spacing), ``min_rulings``,
    ``coplanar_stiffness`` (of the
    turn towards planar strips, 0: off), ``rescale_rounds`` (of :func:`ruling_aligned_field`),
    ``source``: ``"shape"`` the smoothed shape operator (:func:`shape_operator_rulings`),
    ``"normals"`` the normal tensor (:func:`~pipeline.geometry.rulings.tracing.face_ruling_field`) or
    ``"constant_normal"`` that field turned to the constant-normal rulings
    (:func:`~pipeline.geometry.rulings.tracing.constant_normal_field`)."""

    spacing: float | None = None
    straightness: float = 0.03
    min_length: float | None = None
    crease: float = np.radians(20.0)
    jump: float = np.radians(10.0)
    defect: float = 5e-3
    planar_spread: float | None = None
    min_area: float | None = None
    smoothing: int = 2
    epsilon: float = 0.1
    max_strip_twist: float = np.radians(2.0)
    max_deviation: float | None = None
    min_rulings: int = 2
    coplanar_stiffness: float = 10.0
    rescale_rounds: int = 3
    source: str = "shape"


def _unit(X: np.ndarray) -> np.ndarray:
    return X / np.maximum(np.linalg.norm(X, axis=1, keepdims=True), 1e-300)


def face_shape_operators(V, F, vertex_normals: np.ndarray) -> np.ndarray:
    """``(m,3,3)`` per-face shape operator (the differential of the normal), embedded in 3-D.

    In the face frame ``(e₁, e₂)`` (``e₁`` along the first edge, ``e₂ = N × e₁``) the symmetric
    ``S = [[a, b], [b, c]]`` is the least-squares fit of ``S Δx_k ≈ Δn_k`` over the three edges ``k``
    (``Δx`` the edge vector, ``Δn`` the difference of the vertex normals at its ends, both in the
    frame); returned as ``P S Pᵀ`` with ``P = [e₁ e₂]`` (3×2), so tensors of different faces can be
    averaged."""
    from pipeline.geometry.core.quantities import face_normals

    X = V[F]
    N = face_normals(V, F)
    e1 = _unit(X[:, 1] - X[:, 0])
    e2 = cross(N, e1)
    i, j = [0, 1, 2], [1, 2, 0]
    dx, dn = X[:, j] - X[:, i], vertex_normals[F][:, j] - vertex_normals[F][:, i]
    x = np.stack([np.einsum("mki,mi->mk", dx, e1), np.einsum("mki,mi->mk", dx, e2)], -1)
    n = np.stack([np.einsum("mki,mi->mk", dn, e1), np.einsum("mki,mi->mk", dn, e2)], -1)
    m = len(F)
    M = np.zeros((m, 6, 3))
    rhs = np.zeros((m, 6))
    M[:, 0::2, 0], M[:, 0::2, 1], rhs[:, 0::2] = x[:, :, 0], x[:, :, 1], n[:, :, 0]     # a x₀ + b x₁ = n₀
    M[:, 1::2, 1], M[:, 1::2, 2], rhs[:, 1::2] = x[:, :, 0], x[:, :, 1], n[:, :, 1]     # b x₀ + c x₁ = n₁
    abc = np.linalg.solve(np.einsum("mki,mkj->mij", M, M), np.einsum("mki,mk->mi", M, rhs)[..., None])[..., 0]
    S2 = np.stack([np.stack([abc[:, 0], abc[:, 1]], -1), np.stack([abc[:, 1], abc[:, 2]], -1)], 1)
    P = np.stack([e1, e2], -1)
    return np.einsum("mia,mab,mjb->mij", P, S2, P)


def smoothed_face_tensors(F, T: np.ndarray, area: np.ndarray, rounds: int) -> np.ndarray:
    """``T (m,3,3)`` averaged ``rounds`` times over each face and its edge neighbours (area weighted)."""
    from pipeline.geometry.core.topology import face_adjacency

    m = len(F)
    adj = face_adjacency(F)
    f, g = np.repeat(np.arange(m), 3), adj.ravel()
    ok = g >= 0
    W = sp.coo_matrix((np.r_[area[g[ok]], area], (np.r_[f[ok], np.arange(m)], np.r_[g[ok], np.arange(m)])),
                      shape=(m, m)).tocsr()
    W = sp.diags(1.0 / np.asarray(W.sum(axis=1)).ravel()) @ W
    T = T.reshape(m, 9)
    for _ in range(rounds):
        T = W @ T
    return T.reshape(m, 3, 3)


def shape_operator_rulings(V, F, rounds: int):
    """``(direction (m,3), bend (m,))``: per face the ruling line field, the eigenvector of the smoothed
    (:func:`smoothed_face_tensors`) shape operator (:func:`face_shape_operators`, angle-weighted vertex
    normals), projected to the face plane, of the smaller absolute principal curvature (the direction of
    zero normal curvature on a developable), and the larger absolute principal curvature ``|κ|``."""
    from pipeline.geometry.core.quantities import face_normals, vertex_normals

    N = face_normals(V, F)
    T = smoothed_face_tensors(F, face_shape_operators(V, F, vertex_normals(V, F, weighting="angle")),
                              face_areas(V, F), rounds)
    P = np.eye(3)[None] - N[:, :, None] * N[:, None, :]
    T = P @ (0.5 * (T + T.transpose(0, 2, 1))) @ P
    # the normal is an eigenvector of eigenvalue 0, as is the ruling of a developable: lift the normal's
    # far above the others so the two tangent eigenvectors are the two smallest
    lift = 10.0 * (np.abs(T).reshape(len(F), 9).max(axis=1) + 1.0)
    w, vec = np.linalg.eigh(T + lift[:, None, None] * N[:, :, None] * N[:, None, :])
    wt = np.abs(w[:, :2])
    k = np.argmin(wt, axis=1)
    d = vec[np.arange(len(F)), :, k]
    d = _unit(d - np.einsum("ij,ij->i", d, N)[:, None] * N)
    return d, wt.max(axis=1)


def merge_small_regions(region: np.ndarray, pairs: np.ndarray, area: np.ndarray, min_area: float,
                        rounds: int = 4) -> np.ndarray:
    """Region labels with every region below ``min_area`` joined to the region it shares most face pairs
    ``pairs (e,2)`` with, provided that one is at least ``min_area`` (repeated ``rounds`` times, so chains
    of small regions reach a large one).  Returns labels renumbered ``0..``."""
    region = region.copy()
    for _ in range(rounds):
        size = np.bincount(region, weights=area)
        a, b = region[pairs[:, 0]], region[pairs[:, 1]]
        cross_ = a != b
        a, b = a[cross_], b[cross_]
        src = np.concatenate([a, b])
        dst = np.concatenate([b, a])
        keep = (size[src] < min_area) & (size[dst] >= min_area)
        if not keep.any():
            break
        src, dst = src[keep], dst[keep]
        key, count = np.unique(np.stack([src, dst], 1), axis=0, return_counts=True)
        # for each small region, the large neighbour with the most shared face pairs
        order = np.lexsort((-count, key[:, 0]))
        key = key[order]
        first = np.r_[True, key[1:, 0] != key[:-1, 0]]
        target = np.arange(len(size))
        target[key[first, 0]] = key[first, 1]
        region = target[region]
    return np.unique(region, return_inverse=True)[1].ravel()


def ruling_regions(V, F, direction: np.ndarray, spread: np.ndarray, phi_pairs: np.ndarray, pairs: np.ndarray,
                   pair_edges: np.ndarray, defect: np.ndarray, settings: FieldSettings, planar_spread: float,
                   min_area: float):
    """``(region (m,), planar (nr,))``: the region label of every face and whether the region is near-planar.

    Faces ``pairs (e,2)`` across the interior edges ``pair_edges (e,2)`` (dihedral ``phi_pairs``) are
    joined unless the edge is a crease (``|φ| > settings.crease``), a seam edge (both end vertices
    ``|defect| > settings.defect``), the two faces differ in planarity (``spread < planar_spread``) or,
    both curved, their ruling lines ``direction`` differ by more than ``settings.jump``
    (``|r_f · r_g| < cos jump``).  Then :func:`merge_small_regions`."""
    from pipeline.geometry.core.topology import graph_components

    m = len(F)
    flat = spread < planar_spread
    f, g = pairs[:, 0], pairs[:, 1]
    seam = (np.abs(defect) > settings.defect)[pair_edges].all(axis=1)
    crease = np.abs(phi_pairs) > settings.crease
    same_kind = flat[f] == flat[g]
    aligned = flat[f] | (np.abs(np.einsum("ij,ij->i", direction[f], direction[g])) >= np.cos(settings.jump))
    join = ~seam & ~crease & same_kind & aligned
    _, region = graph_components(m, pairs[join])
    region = np.unique(region, return_inverse=True)[1].ravel()
    area = face_areas(V, F)
    region = merge_small_regions(region, pairs[~crease], area, min_area)
    nr = int(region.max()) + 1
    flat_area = np.bincount(region, weights=area * flat, minlength=nr)
    planar = flat_area > 0.5 * np.bincount(region, weights=area, minlength=nr)
    return region, planar


def tree_signs(n: int, pairs: np.ndarray, agree: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``(n,)`` ±1 per node so that the nodes of a spanning forest of the graph ``pairs (e,2)`` agree
    along its edges: ``x_g = x_f`` where ``agree`` and ``x_g = −x_f`` otherwise.  The forest is a minimum
    spanning forest for ``weight`` (> 0, small where the sign is sure); signs are multiplied from each
    tree's root by pointer jumping (``log₂ depth`` vectorised rounds)."""
    from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

    if not len(pairs):
        return np.ones(n)
    W = sp.coo_matrix((weight, (pairs[:, 0], pairs[:, 1])), shape=(n, n)).tocsr()
    T = minimum_spanning_tree(W)
    T = T + T.T
    # a virtual root joined to one node of every tree makes the forest one tree for the BFS
    from pipeline.geometry.core.topology import graph_components

    t = T.tocoo()
    _, comp = graph_components(n, np.stack([t.row, t.col], 1))
    _, first = np.unique(comp, return_index=True)
    R = sp.coo_matrix((np.ones(len(first)), (np.full(len(first), n), first)), shape=(n + 1, n + 1))
    G = sp.bmat([[T, None], [None, sp.csr_matrix((1, 1))]]).tocsr() + R + R.T
    _, pred = breadth_first_order(G, n, directed=False, return_predecessors=True)
    pred = pred[:n]
    pred[pred == n] = -1
    pred[pred < 0] = np.flatnonzero(pred < 0)           # roots point to themselves
    # the sign of each tree edge (node, pred[node]) from the pair table
    key = np.minimum(pairs[:, 0], pairs[:, 1]) * (n + 1) + np.maximum(pairs[:, 0], pairs[:, 1])
    order = np.argsort(key)
    nodes = np.arange(n)
    qk = np.minimum(nodes, pred) * (n + 1) + np.maximum(nodes, pred)
    pos = np.clip(np.searchsorted(key[order], qk), 0, len(key) - 1)
    sign = np.where(agree[order][pos], 1.0, -1.0)
    sign[pred == nodes] = 1.0
    for _ in range(64):                                  # pointer jumping: sign to the root
        if np.all(pred[pred] == pred):
            break
        sign = sign * sign[pred]
        pred = pred[pred]
    return sign


def oriented_rulings(V, F, direction: np.ndarray, region: np.ndarray, planar: np.ndarray, pairs: np.ndarray):
    """``(r (m,3), region)``: unit ruling vectors consistently oriented over each region, and the regions
    split along face pairs where they still point against each other (a singular line field).

    Curved regions: :func:`tree_signs` over the face pairs inside the region (weight ``1 − |r_f·r_g|``).
    Planar regions: one direction per region, the principal axis of largest extent of its face
    centroids (area weighted), projected into each face plane."""
    from pipeline.geometry.core.quantities import face_normals
    from pipeline.geometry.core.topology import graph_components

    m = len(F)
    N = face_normals(V, F)
    inside = region[pairs[:, 0]] == region[pairs[:, 1]]
    p = pairs[inside]
    dot = np.einsum("ij,ij->i", direction[p[:, 0]], direction[p[:, 1]])
    sign = tree_signs(m, p, dot >= 0, 1e-6 + 1.0 - np.abs(dot))
    r = direction * sign[:, None]
    # planar regions: the major axis of the region's centroids
    if planar.any():
        on = planar[region]
        r[on] = planar_axes(V, F, region, planar, N)[on]
    # still against each other: a singular field; split the region there
    inside = region[pairs[:, 0]] == region[pairs[:, 1]]
    ok = inside & (np.einsum("ij,ij->i", r[pairs[:, 0]], r[pairs[:, 1]]) > 0)
    _, split = graph_components(m, pairs[ok])
    new = np.unique(np.stack([region, split], 1), axis=0, return_inverse=True)[1].ravel()
    return r, new


def planar_axes(V, F, region: np.ndarray, planar: np.ndarray, N: np.ndarray) -> np.ndarray:
    """``(m,3)``: on the faces of the ``planar`` regions (labels ``region (m,)`` in ``0..nr-1``, -1: no
    region), the principal axis of largest extent of the region's face centroids (area weighted second
    moment), projected into each face plane (``N`` the unit face normals) and normalised; 0 elsewhere."""
    m, nr = len(F), len(planar)
    out = np.zeros((m, 3))
    pr = np.flatnonzero(planar)
    if not len(pr):
        return out
    inside = region >= 0
    region = np.where(inside, region, 0)
    area = np.where(inside, face_areas(V, F), 0.0)
    cen = V[F].mean(axis=1)
    w = np.where(planar[region], area, 0.0)
    tot = np.maximum(np.bincount(region, weights=w, minlength=nr), 1e-300)
    mean = np.stack([np.bincount(region, weights=w * cen[:, i], minlength=nr) for i in range(3)], 1) / tot[:, None]
    d = cen - mean[region]
    C = np.zeros((nr, 3, 3))
    np.add.at(C, region, w[:, None, None] * d[:, :, None] * d[:, None, :])
    _, vec = np.linalg.eigh(C[pr])
    axis = np.zeros((nr, 3))
    axis[pr] = vec[:, :, 2]
    on = planar[region] & inside
    a = axis[region[on]]
    out[on] = _unit(a - np.einsum("ij,ij->i", a, N[on])[:, None] * N[on])
    return out


def region_vertex_copies(F: np.ndarray, region: np.ndarray, n: int):
    """``(Fl (m,3), vertex (nl,), owner (nl,))``: every (region, vertex) pair a local vertex; the faces in
    local indices, each local vertex's mesh vertex and region."""
    key = region[:, None].astype(np.int64) * n + F
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    return inv.reshape(F.shape), uniq % n, uniq // n


def ruling_aligned_field(V, F, r: np.ndarray, region: np.ndarray, epsilon: float, rescale_rounds: int = 0):
    """``(s (nl,), Fl, vertex, owner)``: the scalar field of the module docstring on the
    :func:`region_vertex_copies` of the mesh.

    Per face, with ``G_f (3,3)`` the gradients of the corner hat functions, ``∇s_f = Σ_c s_c G_fc`` and
    ``a_fc = r_f · G_fc``: the normal equations ``Σ_f A_f (a_f a_fᵀ + ε G_f G_fᵀ) s = ε Σ_f A_f G_f λ_f t_f``
    plus ``10⁻⁹ ε`` times the lumped mass (picks the mean of the otherwise free constant), assembled
    by triplets and factorised once (sparse LU; ``G_f G_fᵀ`` summed is the cotan stiffness matrix).
    ``λ_f = 1`` first; each of ``rescale_rounds`` re-solves with ``λ_f`` the solution's ``|∇s_f|``
    (smoothed over two face rings) over its region's area-weighted mean, so rulings that fan out (a
    cone: their spacing grows away from the apex) are not pulled to a constant spacing."""
    from scipy.sparse.linalg import factorized

    from pipeline.geometry.rulings.tracing import MeshFrame

    frame = MeshFrame.of(V, F)
    A = face_areas(V, F)
    t = _unit(cross(frame.N, r))

    def smooth(x, rounds: int = 2):
        W = smoothed_face_tensors(F, np.repeat(x[:, None, None], 9, axis=1).reshape(-1, 3, 3), A, rounds)
        return W[:, 0, 0]

    Fl, vertex, owner = region_vertex_copies(F, region, len(V))
    nl = len(vertex)
    G = frame.G                                          # (m, 3 corners, 3 xyz)
    a = np.einsum("fj,fcj->fc", r, G)
    K = A[:, None, None] * (a[:, :, None] * a[:, None, :] + epsilon * np.einsum("fcj,fdj->fcd", G, G))
    rows = np.repeat(Fl, 3, axis=1).ravel()
    cols = np.tile(Fl, (1, 3)).ravel()
    mass = np.bincount(Fl.ravel(), weights=np.repeat(A / 3.0, 3), minlength=nl)
    scale = max(float(np.median(A)), 1e-300)
    M = sp.coo_matrix((K.ravel(), (rows, cols)), shape=(nl, nl)).tocsr() + sp.diags(1e-9 * epsilon * mass / scale)
    solve = factorized(M.tocsc())
    target = t
    for _ in range(1 + rescale_rounds):
        b = np.bincount(Fl.ravel(), weights=(epsilon * A[:, None] * np.einsum("fcj,fj->fc", G, target)).ravel(),
                        minlength=nl)
        s = solve(b)
        # the spacing of the rulings varies (a cone's fan out): the target takes the solution's own
        # gradient length, smoothed over the face and its neighbours, relative to the region's mean
        g = np.linalg.norm(np.einsum("fc,fcj->fj", s[Fl], G), axis=1)
        g = smooth(g)
        reg = owner[Fl[:, 0]]
        mean = np.bincount(reg, weights=A * g) / np.maximum(np.bincount(reg, weights=A), 1e-300)
        target = t * (g / np.maximum(mean[reg], 1e-300))[:, None]
    return s, Fl, vertex, owner


@dataclass(frozen=True)
class LevelCurves:
    """Level-set curves of :func:`level_set_curves`: points ``P (p,3)`` grouped by curve in curve order
    (``ptr``), each curve's region, level index and value, whether it is closed, and the face of each
    point's first segment (``point_face``)."""

    P: np.ndarray
    ptr: np.ndarray
    region: np.ndarray
    level: np.ndarray
    value: np.ndarray
    closed: np.ndarray
    point_face: np.ndarray


def region_levels(s: np.ndarray, owner: np.ndarray, nr: int, spacing: float, margin: float = 0.1):
    """``(c0 (nr,), step (nr,), count (nr,))``: per region the levels ``c0 + k·step``, ``k < count``, evenly
    spread between ``margin`` spacings inside the region's range of ``s``."""
    lo = np.full(nr, np.inf)
    hi = np.full(nr, -np.inf)
    np.minimum.at(lo, owner, s)
    np.maximum.at(hi, owner, s)
    span = np.maximum(hi - lo - 2 * margin * spacing, 0.0)
    gaps = np.maximum(np.round(span / spacing), 1)
    count = np.where(span > 0, gaps + 1, 0).astype(np.int64)
    return lo + margin * spacing, span / gaps, count


def level_set_curves(V, F, s, Fl, owner, nr: int, spacing: float) -> LevelCurves:
    """Marching triangles of the levels of :func:`region_levels` over every face, joined into curves.

    A level ``c`` crosses the face edge ``(i, j)`` where ``(s_i − c)(s_j − c) < 0`` at
    ``x_i + (c − s_i)/(s_j − s_i) (x_j − x_i)``; the crossings on one mesh edge of one region and level
    are one node, each face's two crossings a segment.  Curves are the components of that graph, put
    in curve order by a breadth-first search from one end of each (a virtual root joined to the ends)."""
    from scipy.sparse.csgraph import breadth_first_order, connected_components

    from pipeline.geometry.core.topology import unique_edges

    _, fe = unique_edges(F)
    reg_f = owner[Fl[:, 0]]
    c0, step, count = region_levels(s, owner, nr, spacing)
    S = s[Fl]
    # regions without a level (narrower than two margins) get none: their faces cross no level
    has = count[reg_f] > 0
    st = np.where(has, np.maximum(step[reg_f], 1e-300), 1.0)
    lo_k = np.where(has, np.ceil((S.min(axis=1) - c0[reg_f]) / st), 0.0)
    hi_k = np.where(has, np.floor((S.max(axis=1) - c0[reg_f]) / st), -1.0)
    lo_k = np.maximum(lo_k, 0).astype(np.int64)
    hi_k = np.minimum(hi_k, count[reg_f] - 1).astype(np.int64)
    n_k = np.maximum(hi_k - lo_k + 1, 0)
    face = np.repeat(np.arange(len(F)), n_k)
    k = lo_k[face] + (np.arange(n_k.sum()) - np.repeat(np.cumsum(n_k) - n_k, n_k))
    c = c0[reg_f[face]] + k * step[reg_f[face]]
    Sf = S[face] - c[:, None]
    Sf = np.where(Sf == 0.0, 1e-300, Sf)                 # a level through a vertex: nudged off it
    X = V[F[face]]
    # edge opposite corner e joins corners e+1, e+2 (unique_edges' fe layout)
    crossing = np.stack([Sf[:, (e + 1) % 3] * Sf[:, (e + 2) % 3] < 0 for e in range(3)], 1)
    ok = crossing.sum(axis=1) == 2
    face, k, c, Sf, X, crossing = face[ok], k[ok], c[ok], Sf[ok], X[ok], crossing[ok]
    if not len(face):               # no level crosses a face (every region narrower than its margins)
        return LevelCurves(P=np.zeros((0, 3)), ptr=np.zeros(1, np.int64), region=np.zeros(0, np.int64),
                           level=np.zeros(0, np.int64), value=np.zeros(0), closed=np.zeros(0, bool),
                           point_face=np.zeros(0, np.int64))
    e_of = np.argsort(~crossing, axis=1, kind="stable")[:, :2]       # the two crossed corners' edges
    rows = np.arange(len(face))[:, None]
    i, j = (e_of + 1) % 3, (e_of + 2) % 3
    si, sj = Sf[rows, i], Sf[rows, j]
    w = si / (si - sj)
    P = X[rows, i] + w[..., None] * (X[rows, j] - X[rows, i])        # (q, 2, 3)
    edge = fe[face[:, None], e_of]                                   # mesh edge ids
    node_key = (reg_f[face][:, None] * (int(count.max()) + 1) + k[:, None]) * (int(fe.max()) + 1) + edge
    uniq, node = np.unique(node_key.ravel(), return_inverse=True)
    node = node.reshape(-1, 2)
    nn = len(uniq)
    pts = np.zeros((nn, 3))
    pts[node.ravel()] = P.reshape(-1, 3)
    nface = np.zeros(nn, np.int64)
    nface[node.ravel()] = np.repeat(face, 2)
    G = sp.coo_matrix((np.ones(len(node)), (node[:, 0], node[:, 1])), shape=(nn, nn)).tocsr()
    G = G + G.T
    ncomp, comp = connected_components(G, directed=False)
    deg = np.asarray((G > 0).sum(axis=1)).ravel()
    # one end per curve (a node of degree 1; any node of a closed curve)
    end_score = np.where(deg == 1, 0, 1)
    order = np.lexsort((np.arange(nn), end_score, comp))
    first = order[np.r_[True, comp[order][1:] != comp[order][:-1]]]
    closed = deg[first] != 1
    R = sp.coo_matrix((np.ones(ncomp), (np.full(ncomp, nn), first)), shape=(nn + 1, nn + 1))
    H = sp.bmat([[G, None], [None, sp.csr_matrix((1, 1))]]).tocsr() + R + R.T
    bfs = breadth_first_order(H, nn, directed=False, return_predecessors=False)[1:]
    depth_order = np.empty(nn, np.int64)
    depth_order[bfs] = np.arange(nn)
    seq = np.lexsort((depth_order, comp))
    ptr = np.concatenate([[0], np.cumsum(np.bincount(comp, minlength=ncomp))])
    reg_n = np.zeros(nn, np.int64)
    reg_n[node.ravel()] = np.repeat(reg_f[face], 2)
    lev_n = np.zeros(nn, np.int64)
    lev_n[node.ravel()] = np.repeat(k, 2)
    val_n = np.zeros(nn)
    val_n[node.ravel()] = np.repeat(c, 2)
    return LevelCurves(P=pts[seq], ptr=ptr, region=reg_n[first], level=lev_n[first], value=val_n[first],
                       closed=closed, point_face=nface[seq])


def straight_pieces(Q: np.ndarray, rel: float, min_length: float) -> list:
    """``[(i, j), ...]``: runs ``Q[i..j]`` of the polyline whose points lie within ``rel`` of its chord
    length of the chord ``Q[i] Q[j]`` and at least ``min_length`` long, found by Douglas–Peucker splits
    at the farthest point (a loop over the pieces of one curve, a handful)."""
    out = []
    stack = [(0, len(Q) - 1)]
    while stack:
        i, j = stack.pop()
        c = Q[j] - Q[i]
        ln = float(np.linalg.norm(c))
        if j - i < 1 or _arc_len(Q[i:j + 1]) < min_length:
            continue
        dist = np.linalg.norm(cross(Q[i:j + 1] - Q[i], np.broadcast_to(c / max(ln, 1e-300), (j - i + 1, 3))), axis=1)
        far = int(np.argmax(dist))
        if dist[far] <= rel * ln:
            if ln >= min_length:
                out.append((i, j))
            continue
        if 0 < far < j - i:
            stack += [(i, i + far), (i + far, j)]
    return out


def link_pieces(region: np.ndarray, level: np.ndarray, A: np.ndarray, B: np.ndarray, reach: float,
                max_turn: float) -> np.ndarray:
    """``next (k,)``: for each ruling piece the piece of the same region one level up that it joins (-1:
    none): the nearest by chord midpoint (a k-d tree over midpoints lifted by region and level, so the
    nearest is on that region and level), mutually nearest, closer than ``reach`` and turned by at most
    ``max_turn``."""
    from scipy.spatial import cKDTree

    k = len(A)
    nxt = np.full(k, -1, np.int64)
    if k < 2:
        return nxt
    mid = 0.5 * (A + B)
    big = 1e3 * (float(np.ptp(mid, axis=0).max()) + reach + 1.0)
    X = np.column_stack([mid, region * big, level * big])
    tree = cKDTree(X)
    up = X.copy()
    up[:, 4] += big
    down = X.copy()
    down[:, 4] -= big
    du, iu = tree.query(up, k=1)
    dd, idn = tree.query(down, k=1)
    iu = np.minimum(iu, k - 1)
    idn = np.minimum(idn, k - 1)
    u = _unit(B - A)
    ok = (du < reach) & (idn[iu] == np.arange(k)) & (level[iu] == level + 1) & (region[iu] == region)
    ok &= np.abs(np.einsum("ij,ij->i", u, u[iu])) >= np.cos(max_turn)
    nxt[ok] = iu[ok]
    return nxt


def _arc_len(Q: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(Q, axis=0), axis=1).sum())


def ruling_field(V, F, settings: FieldSettings, h: float, planar_spread: float = 0.0):
    """``(direction (m,3), spread (m,))``: the ruling line field of ``settings.source`` and how far the
    normal turns across a face (``"shape"``: largest |κ| times the mean edge length ``h``; ``"normals"``:
    the normal tensor's spread; ``"constant_normal"``: the normal tensor's field turned face by face to
    the constant-normal ruling over 8 ``h`` each way,
    :func:`~pipeline.geometry.rulings.tracing.constant_normal_field`, with its spread; faces spreading
    less than ``planar_spread`` are near-planar regions and keep the one-ring direction)."""
    if settings.source == "shape":
        direction, bend = shape_operator_rulings(V, F, settings.smoothing)
        return direction, bend * h
    from pipeline.geometry.rulings.tracing import constant_normal_field, face_ruling_field

    if settings.source == "constant_normal":
        fr = constant_normal_field(V, F, smoothing=settings.smoothing, length=8.0 * h, min_spread=planar_spread)
    else:
        fr = face_ruling_field(V, F, smoothing=settings.smoothing)
    return fr.direction, fr.spread


def developable_regions(V, F, allowed: np.ndarray, settings: FieldSettings, planar_spread: float, min_area: float,
                        h: float):
    """``(region (m,), planar (nr,), r (m,3))``: the :func:`ruling_regions` of the ``allowed`` faces
    (-1 elsewhere, numbered ``0..nr-1``), split where the oriented field flips
    (:func:`oriented_rulings`), whether each is near-planar (most of its area), and the oriented
    ruling vectors."""
    from pipeline.geometry.core.quantities import angle_defect, dihedral_angles
    from pipeline.geometry.core.topology import edge_faces, unique_edges
    from pipeline.geometry.rulings.tracing import concentrated_defect

    direction, spread = ruling_field(V, F, settings, h, planar_spread)
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    phi = dihedral_angles(V, F, edges=(E, fe), edge_faces=ef)
    inner = (ef[:, 0] >= 0) & (ef[:, 1] >= 0) & allowed[np.maximum(ef[:, 0], 0)] & allowed[np.maximum(ef[:, 1], 0)]
    pairs = ef[inner]
    # faces outside ``allowed`` join nothing (no pairs reach them): singletons, dropped below
    K = concentrated_defect(F, angle_defect(V, F))      # seams: defects that stand out, not the noise
    region, planar = ruling_regions(V, F, direction, spread, phi[inner], pairs, E[inner], K,
                                    settings, planar_spread, min_area)
    r, split = oriented_rulings(V, F, direction, region, planar, pairs)
    planar_f = planar[region]
    region = np.where(allowed, split, -1)
    region = np.unique(region, return_inverse=True)[1].ravel() - (0 if allowed.all() else 1)
    nr = int(region.max()) + 1
    area = face_areas(V, F)
    inr = region >= 0
    planar = np.bincount(region[inr], weights=(area * planar_f)[inr], minlength=nr) > \
        0.5 * np.bincount(region[inr], weights=area[inr], minlength=nr)
    return region, planar, r


@dataclass(frozen=True)
class Pieces:
    """Straight pieces of level-set curves (:func:`curve_pieces`): the curve of each, its ends ``A``,
    ``B`` (oriented along the region's field), its straightness (largest distance of the curve's points
    to the chord) and the face under its middle."""

    curve: np.ndarray
    A: np.ndarray
    B: np.ndarray
    straightness: np.ndarray
    face: np.ndarray


def curve_pieces(curves: LevelCurves, r: np.ndarray, faces: np.ndarray, rel: float, min_length: float) -> Pieces:
    """The :func:`straight_pieces` of every open curve, each read as its chord and oriented so that
    ``(B − A) · r > 0`` at the face under its middle (``faces`` maps the curves' point faces to mesh
    faces).  A loop over the curves (a few hundred): Douglas–Peucker is sequential."""
    rows = []
    for q in np.flatnonzero(~curves.closed):
        Q = curves.P[curves.ptr[q]:curves.ptr[q + 1]]
        for i, j in straight_pieces(Q, rel, min_length):
            a, b = Q[i], Q[j]
            mid = faces[curves.point_face[curves.ptr[q] + (i + j) // 2]]
            if np.dot(b - a, r[mid]) < 0:
                a, b = b, a
            c = (b - a) / np.linalg.norm(b - a)
            dev = float(np.linalg.norm(cross(Q[i:j + 1] - a, np.broadcast_to(c, (j - i + 1, 3))), axis=1).max())
            rows.append((q, a, b, dev, mid))
    return Pieces(curve=np.array([x[0] for x in rows], np.int64), A=np.array([x[1] for x in rows]).reshape(-1, 3),
                  B=np.array([x[2] for x in rows]).reshape(-1, 3), straightness=np.array([x[3] for x in rows]),
                  face=np.array([x[4] for x in rows], np.int64))


def level_chains(region: np.ndarray, level: np.ndarray, nxt: np.ndarray):
    """``(order, bounds)``: the pieces joined by ``nxt`` (:func:`link_pieces`) as chains, each in level
    order: chain ``c`` is ``order[bounds[c]:bounds[c+1]]``."""
    from pipeline.geometry.core.topology import graph_components

    has = nxt >= 0
    _, chain = graph_components(len(nxt), np.stack([np.flatnonzero(has), nxt[has]], 1))
    order = np.lexsort((level, chain))
    return order, np.flatnonzero(np.r_[True, chain[order][1:] != chain[order][:-1], True])


def planar_strip_runs(a: np.ndarray, b: np.ndarray, normals: np.ndarray, settings: FieldSettings, mesh_distance,
                      max_dev: float, stats: dict):
    """``(a, b, runs)``: the rulings ``a_j b_j`` of one chain turned (at most 5°, about their midpoints,
    ``settings.coplanar_stiffness``; ``normals`` the mesh normals under them) towards planar strips
    (:func:`~pipeline.geometry.rulings.traced_strips.coplanar_rulings`), and the runs (arrays of ruling
    positions, at least ``settings.min_rulings``) between the strips that twist more than
    ``settings.max_strip_twist`` (:func:`~pipeline.geometry.rulings.traced_strips.strip_normal_angle`) or
    leave the mesh by more than ``max_dev``; counts those in ``stats``.

    Where such a strip's fault is one ruling — it crosses its neighbour where a fan's rulings crowd
    (the strip folds over, 180°), or it is turned against the rest — the strip across it, from the
    ruling before it to the one after, is tried: if that passes, the ruling is dropped and the run goes
    on (``stats["rulings_dropped_to_link"]``; up to three rounds)."""
    from pipeline.geometry.rulings.traced_strips import coplanar_rulings, strip_mesh_distance, strip_normal_angle

    if settings.coplanar_stiffness:
        c, half = 0.5 * (a + b), 0.5 * np.linalg.norm(b - a, axis=1)
        u = (b - a) / (2 * half)[:, None]
        n = _unit(normals - np.einsum("ij,ij->i", normals, u)[:, None] * u)
        u = coplanar_rulings(c, u, n, 2 * half, settings.coplanar_stiffness)
        a, b = c - half[:, None] * u, c + half[:, None] * u

    def links(i, j):
        """Whether the strips between rulings ``i[k]`` and ``j[k]`` pass, and which failed the twist."""
        A = np.stack([a[i], a[j]], 1).reshape(-1, 3)
        B = np.stack([b[i], b[j]], 1).reshape(-1, 3)
        twisted = strip_normal_angle(A, B)[0::2] > settings.max_strip_twist
        off = ~twisted & (strip_mesh_distance(mesh_distance, A, B)[0::2] > max_dev)
        return ~twisted & ~off, twisted, off

    idx = np.arange(len(a))
    ok, twisted, off = links(idx[:-1], idx[1:])
    stats["strips_twisted"] += int(twisted.sum())
    stats["strips_off_surface"] += int(off.sum())
    for _ in range(3):
        br = np.flatnonzero(~ok)
        if not len(br):
            break
        # drop the ruling after the break (bridge br -> br + 2) or, failing that, the one before it
        after = br[br + 2 < len(idx)]
        before = br[br >= 1]
        ok_after = links(idx[after], idx[after + 2])[0] if len(after) else np.zeros(0, bool)
        ok_before = links(idx[before - 1], idx[before + 1])[0] if len(before) else np.zeros(0, bool)
        drop = np.zeros(len(idx), dtype=bool)
        drop[after[ok_after] + 1] = True
        left = np.setdiff1d(before[ok_before], after[ok_after])
        drop[left] = True
        drop[0] = drop[-1] = False                 # a chain's end rulings are dropped by the split instead
        drop &= ~np.r_[False, drop[:-1]]           # never two neighbours at once: re-tested next round
        if not drop.any():
            break
        stats["rulings_dropped_to_link"] = stats.get("rulings_dropped_to_link", 0) + int(drop.sum())
        idx = idx[~drop]
        ok = links(idx[:-1], idx[1:])[0]
    cuts = np.concatenate([[0], np.flatnonzero(~ok) + 1, [len(idx)]])
    return a, b, [idx[lo:hi] for lo, hi in zip(cuts[:-1], cuts[1:]) if hi - lo >= settings.min_rulings]


def strip_distances(faces: np.ndarray, s_face: np.ndarray, cen: np.ndarray, values: np.ndarray, A: np.ndarray,
                    B: np.ndarray):
    """``(strip, distance)`` for the candidate ``faces`` (field values ``s_face``, centroids ``cen``) of a
    patch with rulings ``A_j B_j`` at levels ``values``: the strip their value falls in (the first or
    last beyond the end rulings) and the distance of the centroid to that strip's quad (two
    triangles)."""
    from pipeline.geometry.core.distance import closest_points_on_triangles

    j = np.clip(np.searchsorted(values, s_face[faces]) - 1, 0, len(values) - 2)
    c = cen[faces]
    d0 = np.linalg.norm(c - closest_points_on_triangles(c, A[j], A[j + 1], B[j + 1]), axis=1)
    d1 = np.linalg.norm(c - closest_points_on_triangles(c, A[j], B[j + 1], B[j]), axis=1)
    return j, np.minimum(d0, d1)


def field_patches(V, F, allowed: np.ndarray, settings: FieldSettings, dihedral_tol: float,
                  planar_regions: np.ndarray | None = None):
    """Patches of level-set rulings over the ``allowed`` faces (module docstring): a
    :class:`~pipeline.geometry.rulings.traced_strips.TracedStrips` whose ``stats`` count regions,
    curves, pieces and links, plus ``(region (m,), planar (nr,))`` for the report (-1 outside
    ``allowed``).  Loops over the chains of linked pieces and their runs (tens to hundreds).
    ``planar_regions (m,)``: region labels of faces known to be planar (any integers, -1 outside
    ``allowed``) instead of :func:`developable_regions`; each gets one ruling direction
    (:func:`planar_axes`), so its level sets are exactly parallel lines."""
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.core.quantities import angle_defect, face_normals
    from pipeline.geometry.rulings.traced_strips import TracedPatch, TracedStrips, extrapolated_end_rulings
    from pipeline.geometry.rulings.tracing import concentrated_defect

    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    m = len(F)
    K = concentrated_defect(F, angle_defect(V, F))
    face_patch, face_strip = np.full(m, -1, np.int64), np.full(m, -1, np.int64)
    if not allowed.any():          # nothing left to cover (e.g. edge patches cover every face)
        return (TracedStrips(patches=[], face_patch=face_patch, face_strip=face_strip, spines=[],
                             stats={"spines": 0, "regions": 0, "patches": 0}, allowed=allowed, defect=K),
                np.full(m, -1, np.int64), np.zeros(0, bool))
    h = float(np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean())
    spacing = settings.spacing or h
    min_length = settings.min_length or 2.0 * spacing
    min_area = settings.min_area or 4.0 * spacing ** 2
    planar_spread = settings.planar_spread if settings.planar_spread is not None else 0.5 * dihedral_tol
    if planar_regions is None:
        region, planar, r = developable_regions(V, F, allowed, settings, planar_spread, min_area, h)
    else:
        labels = np.where(allowed, planar_regions, -1)
        region = np.unique(labels, return_inverse=True)[1].ravel() - (1 if (labels < 0).any() else 0)
        planar = np.ones(int(region.max()) + 1, dtype=bool)
        r = planar_axes(V, F, region, planar, face_normals(V, F))
    nr = len(planar)
    sel = np.flatnonzero(region >= 0)
    s, Fl, _, owner = ruling_aligned_field(V, F[sel], r[sel], region[sel], settings.epsilon,
                                          settings.rescale_rounds)
    curves = level_set_curves(V, F[sel], s, Fl, owner, nr, spacing)
    pc = curve_pieces(curves, r, sel, settings.straightness, min_length)
    p_region, p_level, p_value = curves.region[pc.curve], curves.level[pc.curve], curves.value[pc.curve]
    nxt = link_pieces(p_region, p_level, pc.A, pc.B, 2.5 * spacing, np.radians(20.0))
    order, bounds = level_chains(p_region, p_level, nxt)
    mesh_distance = MeshDistance(V, F)
    normals = face_normals(V, F)
    stats = {"spines": 0, "regions": nr, "planar_regions": int(planar.sum()), "curves": len(curves.ptr) - 1,
             "pieces": len(pc.A), "pieces_linked": int((nxt >= 0).sum()), "strips_twisted": 0, "strips_off_surface": 0,
             "end_rulings": 0, "rulings_dropped_to_link": 0}
    cen = V[F].mean(axis=1)
    s_face = np.zeros(m)
    s_face[sel] = s[Fl].mean(axis=1)
    faces_of_region = np.split(np.argsort(region, kind="stable")[np.sum(region < 0):],
                               np.cumsum(np.bincount(region[region >= 0], minlength=nr))[:-1])
    patches = []
    best = np.full(m, 0.5 * spacing)            # a face goes to the nearest strip quad within half a spacing
    max_dev = (settings.max_deviation * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
               if settings.max_deviation is not None else 0.25 * spacing)
    runs, straight, region_of, outer = [], [], [], []
    for c0, c1 in zip(bounds[:-1], bounds[1:]):
        ids = order[c0:c1]
        if len(ids) < settings.min_rulings:
            continue
        a, b, found = planar_strip_runs(pc.A[ids], pc.B[ids], normals[pc.face[ids]], settings, mesh_distance,
                                        max_dev, stats)
        for k, at in enumerate(found):
            runs.append((a[at], b[at], p_value[ids[at]]))
            straight.append(pc.straightness[ids[at]])
            region_of.append(p_region[ids[0]])
            # a run is extended only where no other run of its chain follows (where the chain was
            # split at a twisted strip, both runs' extensions would lay strips over each other)
            outer.append((k == 0, k == len(found) - 1))
    longer = extrapolated_end_rulings(runs, mesh_distance, settings.max_strip_twist, max_dev, min_length,
                                      snap=planar_regions is None, ends=np.array(outer, bool).reshape(-1, 2))
    for (a0, _, v0), (ra, rb, values), st, reg in zip(runs, longer, straight, region_of):
        stats["end_rulings"] += len(ra) - len(a0)
        first = int(values[0] != v0[0])         # a ruling was added before the first (its level differs)
        straightness = np.zeros(len(ra))
        straightness[first:first + len(a0)] = st
        mine = faces_of_region[reg]
        j, dist = strip_distances(mine, s_face, cen, values, ra, rb)
        near = dist <= best[mine]
        got = mine[near]
        face_patch[got], face_strip[got], best[got] = len(patches), j[near], dist[near]
        patches.append(TracedPatch(A=ra, B=rb, polylines=[np.stack([x, y]) for x, y in zip(ra, rb)],
                                   straightness=straightness, closed=False))
    stats["patches"] = len(patches)
    res = TracedStrips(patches=patches, face_patch=face_patch, face_strip=face_strip, spines=[], stats=stats,
                       allowed=allowed, defect=K)
    return res, region, planar
