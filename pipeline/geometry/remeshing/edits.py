"""Batched edge edits on plain ``(V, F)`` arrays: split, collapse and flip, many edges at once.

Conventions (DESIGN.md): ``V (n,3) float64``, ``F (m,3) int64``, counter-clockwise = outward.

Every pass rebuilds the edge topology (:class:`EdgeTopology`, one ``np.unique`` over the
half-edges) at the start of every batch:

* **split** (:func:`split_long_edges`) — every edge longer than a bound (``4/3 L`` in isotropic
  remeshing) is split at its midpoint at once; each face is re-triangulated by a template chosen
  from the number of its split edges (1 → 2 faces, 2 → 3 faces with the shorter quad diagonal,
  3 → 4 faces).
* **collapse** (:func:`collapse_edges`) — candidate edges are validated in a batch (link
  condition, no new edge longer than a bound, no flipped/degenerate face, boundary rules,
  optionally a bound on the surface change) and placed at the endpoint or midpoint of least
  quadric error (so tips and creases are not eroded). An independent set is chosen Luby-style: a
  candidate wins when it has the highest priority (shortest edge) among all candidates whose
  region (the vertices of the faces around both endpoints) meets its own. Winners have disjoint
  regions, so their checks stay valid when all are applied at once.
* **flip** (:func:`flip_edges`) — interior edges whose flip lowers ``Σ (valence − target)²``
  (target 6 inside, 4 on the boundary) or, in clean-up, non-Delaunay edges (opposite angles
  summing to more than π), or, on a developed mesh, edges whose quad's other diagonal runs closer
  to the ruling direction, are flipped in batches whose winners share no vertex.

Collapses use the link condition and never merge two boundary vertices across an interior edge,
and boundary loops of three edges are never shortened, so genus and boundary loop count are
invariant under every edit.

Python-level loops run over batches (rounds) of operations, never over vertices or faces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.geometry.core.distance import closest_points_on_triangles
from pipeline.geometry.core.quantities import (corner_angles, face_normals_unnormalized, triangle_corner_angles,
                                               triangle_normals_unnormalized)
from pipeline.geometry.core.topology import graph_components, vertex_incidence

__all__ = ["EdgeTopology", "edge_topology", "drop_unreferenced", "split_long_edges", "collapse_edges", "flip_edges"]


def _gather(ptr: np.ndarray, data: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ragged gather: for each ``keys[j]`` its CSR entries; returns ``(owner j, entries)``."""
    cnt = ptr[keys + 1] - ptr[keys]
    owner = np.repeat(np.arange(len(keys), dtype=np.int64), cnt)
    off = np.arange(len(owner), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return owner, data[np.repeat(ptr[keys], cnt) + off]


@dataclass(frozen=True)
class EdgeTopology:
    """Edge tables of a manifold triangle mesh, rebuilt at the start of every batch of edits
    (:func:`edge_topology`).

    ``n, m`` vertex and face counts; ``ukey (ne,)`` sorted edge keys ``lo·n + hi``; ``E (ne,2)``
    the edges ``(lo, hi)``; ``fe (m,3)`` the edge opposite each corner; ``ecount (ne,)`` faces per
    edge; ``ef (ne,2)`` the faces of each edge and ``ec (ne,2)`` the corner of each opposite the
    edge (``-1`` where a boundary edge has no second face); ``bedge (ne,)`` / ``bvert (n,)``
    boundary edges and vertices; ``valence (n,)``; ``vf_ptr, vf`` the vertex → face CSR
    (:func:`~pipeline.geometry.core.topology.vertex_incidence`); ``vv_ptr, vv`` the vertex →
    neighbour CSR.
    """

    n: int
    m: int
    ukey: np.ndarray
    E: np.ndarray
    fe: np.ndarray
    ecount: np.ndarray
    ef: np.ndarray
    ec: np.ndarray
    bedge: np.ndarray
    bvert: np.ndarray
    valence: np.ndarray
    vf_ptr: np.ndarray
    vf: np.ndarray
    vv_ptr: np.ndarray
    vv: np.ndarray

    def has_edge(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``(k,) bool``: whether the vertex pairs ``(u[j], w[j])`` are edges."""
        key = np.minimum(u, w) * self.n + np.maximum(u, w)
        pos = np.clip(np.searchsorted(self.ukey, key), 0, len(self.ukey) - 1)
        return self.ukey[pos] == key

    def boundary_loop_sizes(self) -> np.ndarray:
        """Per vertex: number of edges of its boundary loop (0 for interior vertices)."""
        B = self.E[self.bedge]
        out = np.zeros(self.n, dtype=np.int64)
        if len(B) == 0:
            return out
        _, lab = graph_components(self.n, B)
        size = np.bincount(lab[B[:, 0]], minlength=lab.max() + 1)
        out[self.bvert] = size[lab[self.bvert]]
        return out


def edge_topology(F: np.ndarray, n: int) -> EdgeTopology:
    """The :class:`EdgeTopology` of faces ``F (m,3)`` on ``n`` vertices (one ``np.unique`` over the
    half-edges). Raises ``ValueError`` if an edge has more than two faces."""
    m = len(F)
    a = F[:, [1, 2, 0]].ravel()
    b = F[:, [2, 0, 1]].ravel()
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * n + hi
    ukey, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    if len(cnt) and cnt.max() > 2:
        raise ValueError("non-manifold edge in remeshing input")
    E = np.stack([ukey // n, ukey % n], axis=1)
    order = np.argsort(inv, kind="stable")
    start = np.cumsum(cnt) - cnt
    h0 = order[start]
    h1 = np.where(cnt == 2, order[np.minimum(start + 1, len(order) - 1)], -1)
    ef = np.stack([h0 // 3, np.where(h1 >= 0, h1 // 3, -1)], axis=1)
    ec = np.stack([h0 % 3, np.where(h1 >= 0, h1 % 3, -1)], axis=1)  # corner opposite
    bedge = cnt == 1
    bvert = np.zeros(n, dtype=bool)
    bvert[E[bedge].ravel()] = True
    vf_ptr, vf = vertex_incidence(F, n)
    EE = np.concatenate([E, E[:, ::-1]])
    order = np.argsort(EE[:, 0], kind="stable")
    vv_ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(EE[:, 0], minlength=n), out=vv_ptr[1:])
    return EdgeTopology(n=n, m=m, ukey=ukey, E=E, fe=inv.reshape(m, 3), ecount=cnt, ef=ef, ec=ec, bedge=bedge,
                        bvert=bvert, valence=np.bincount(E.ravel(), minlength=n), vf_ptr=vf_ptr, vf=vf,
                        vv_ptr=vv_ptr, vv=EE[order, 1])


def _vertex_quadrics(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted plane quadrics ``(n,4,4)`` summed over each vertex's faces."""
    nr = face_normals_unnormalized(V, F)
    a = np.linalg.norm(nr, axis=1)
    nu = nr / np.maximum(a, 1e-300)[:, None]
    pl = np.concatenate([nu, -np.einsum("ij,ij->i", nu, V[F[:, 0]])[:, None]], axis=1)
    Qf = (0.5 * a)[:, None, None] * pl[:, :, None] * pl[:, None, :]
    Q = np.zeros((len(V), 16))
    Qf = Qf.reshape(-1, 16)
    idx = F.ravel()
    Qr = np.repeat(Qf, 3, axis=0)
    for j in range(16):
        Q[:, j] = np.bincount(idx, weights=Qr[:, j], minlength=len(V))
    return Q.reshape(-1, 4, 4)


def drop_unreferenced(V: np.ndarray, F: np.ndarray, flags: np.ndarray | None = None):
    """Drop the vertices no face references, keeping the order of the others (deterministic).

    Returns ``(V_new, F_new, flags_new)``: ``F`` renumbered, per-vertex ``flags`` (optional, e.g.
    locked corners) filtered alike (``None`` if not given).
    """
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return V[used], remap[F], None if flags is None else flags[used]


def _luby(prio_rank: np.ndarray, owner: np.ndarray, region: np.ndarray, n: int, max_iter: int = 8) -> np.ndarray:
    """Independent set of candidates with pairwise disjoint vertex regions.

    ``prio_rank``: unique ranks per candidate (lower = more urgent); ``(owner, region)`` lists the
    region vertices of every candidate. Repeated rounds: a live candidate wins when its rank is the
    minimum over all live candidates touching any of its vertices; candidates touching a winner's
    vertices die. Returns a boolean mask of winners.
    """
    k = len(prio_rank)
    win = np.zeros(k, dtype=bool)
    alive = np.ones(k, dtype=bool)
    blocked = np.zeros(n, dtype=bool)
    big = np.iinfo(np.int64).max
    for _ in range(max_iter):
        live_pair = alive[owner]
        if not live_pair.any():
            break
        vmin = np.full(n, big, dtype=np.int64)
        np.minimum.at(vmin, region[live_pair], prio_rank[owner[live_pair]])
        # candidate minimum of vmin over its region
        cmin = np.full(k, big, dtype=np.int64)
        np.minimum.at(cmin, owner, vmin[region])
        new = alive & (cmin == prio_rank)
        if not new.any():
            break
        win |= new
        blocked[region[new[owner]]] = True
        hit = np.zeros(k, dtype=bool)
        hit[owner[blocked[region]]] = True
        alive &= ~hit
        alive &= ~win
    return win


def _ranks(*keys) -> np.ndarray:
    """Rank of every element under lexicographic ordering by ``keys`` (last key primary)."""
    order = np.lexsort(keys)
    r = np.empty(len(order), dtype=np.int64)
    r[order] = np.arange(len(order))
    return r


def split_long_edges(V, F, flags, high):
    """Split every edge longer than ``high`` at its midpoint (one batch, templates per face)."""
    T = edge_topology(F, len(V))
    E = T.E
    el = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    if np.ndim(high):  # per-vertex thresholds -> per-edge mean
        high = 0.5 * (high[E[:, 0]] + high[E[:, 1]])
    split = el > high
    ns = int(split.sum())
    if ns == 0:
        return V, F, flags, 0
    n = len(V)
    newid = np.full(len(E), -1, dtype=np.int64)
    newid[split] = n + np.arange(ns)
    Vn = np.concatenate([V, 0.5 * (V[E[split, 0]] + V[E[split, 1]])])
    flags_n = np.concatenate([flags, np.zeros(ns, dtype=flags.dtype)])
    X = newid[T.fe]  # (m,3) midpoint of the edge opposite corner i, or -1
    s = X >= 0
    cnt = s.sum(axis=1)
    out = [F[cnt == 0]]
    # one split edge: opposite corner i
    f1 = np.flatnonzero(cnt == 1)
    if len(f1):
        i = np.argmax(s[f1], axis=1)
        vi = F[f1, i]
        vj = F[f1, (i + 1) % 3]
        vk = F[f1, (i + 2) % 3]
        x = X[f1, i]
        out += [np.stack([vi, vj, x], 1), np.stack([vi, x, vk], 1)]
    f2 = np.flatnonzero(cnt == 2)
    if len(f2):
        i = np.argmin(s[f2], axis=1)  # unsplit edge opposite corner i
        vi = F[f2, i]
        vj = F[f2, (i + 1) % 3]
        vk = F[f2, (i + 2) % 3]
        xj = X[f2, (i + 1) % 3]  # on edge (vk, vi)
        xk = X[f2, (i + 2) % 3]  # on edge (vi, vj)
        d1 = np.linalg.norm(Vn[xk] - Vn[vk], axis=1)
        d2 = np.linalg.norm(Vn[vj] - Vn[xj], axis=1)
        use1 = (d1 <= d2)[:, None]
        out.append(np.stack([vi, xk, xj], 1))
        out.append(np.where(use1, np.stack([xk, vj, vk], 1), np.stack([xk, vj, xj], 1)))
        out.append(np.where(use1, np.stack([xk, vk, xj], 1), np.stack([vj, vk, xj], 1)))
    f3 = np.flatnonzero(cnt == 3)
    if len(f3):
        v0, v1, v2 = F[f3, 0], F[f3, 1], F[f3, 2]
        x0, x1, x2 = X[f3, 0], X[f3, 1], X[f3, 2]
        out += [np.stack([v0, x2, x1], 1), np.stack([v1, x0, x2], 1), np.stack([v2, x1, x0], 1),
                np.stack([x0, x1, x2], 1)]
    Fn = np.concatenate(out).astype(np.int64)
    return Vn, Fn, flags_n, ns


def collapse_edges(V, F, flags, cand_mask_fn, high, normal_cos=0.2, min_angle_new=None, rounds=50,
                   max_error=None):
    """Batched edge collapses.

    ``cand_mask_fn(V, F, T) -> (edge_mask, priority)`` selects the candidate edges of a round.
    ``flags`` marks locked boundary corners. ``min_angle_new`` (radians, optional) rejects
    collapses that create a face with a smaller angle than both this value and the smallest
    angle among the faces they replace. ``high``: bound on the new edges, a number or a callable
    ``V -> per-vertex bound`` (an edge is bounded by the smaller value of its ends). ``max_error``
    (optional) bounds the distance of the removed (and a moved kept) vertex to the new fan.
    Returns ``(V, F, flags, total collapses)``.
    """
    total = 0
    for _ in range(rounds):
        n = len(V)
        T = edge_topology(F, n)
        emask, prio = cand_mask_fn(V, F, T)
        ce = np.flatnonzero(emask)
        if len(ce) == 0:
            break
        u, w = T.E[ce, 0], T.E[ce, 1]
        bu, bw = T.bvert[u], T.bvert[w]
        be = T.bedge[ce]
        lu, lw = flags[u].astype(bool), flags[w].astype(bool)
        loop_sz = T.boundary_loop_sizes()
        ok = np.ones(len(ce), dtype=bool)
        # interior edge joining two boundary vertices would pinch the surface
        ok &= ~((bu & bw) & ~be)
        # boundary loops of three edges must stay
        ok &= ~(be & (loop_sz[u] <= 3))
        # which endpoint is removed (r) and which is kept (k), and where the kept one goes (p):
        # the allowed option with the smallest quadric error of the two stars (Garland–Heckbert
        # quadrics of the current faces), so that tips and creases are not eroded. Options: remove
        # u (p = V[w]), remove w (p = V[u]), midpoint (both interior only). Mixed interior/boundary
        # edges keep the boundary vertex; boundary edges keep a locked corner.
        Q = _vertex_quadrics(V, F)
        Quw = Q[u] + Q[w]
        opts = np.stack([V[w], V[u], 0.5 * (V[u] + V[w])], 1)  # (k,3,3)
        h = np.concatenate([opts, np.ones(opts.shape[:2] + (1,))], axis=2)
        cost = np.einsum("kai,kij,kaj->ka", h, Quw, h)
        allow = np.ones((len(ce), 3), dtype=bool)
        both_interior = ~bu & ~bw
        allow[:, 2] = both_interior
        allow[:, 0] &= ~bu | (be & ~lu)  # removing u: u interior, or u an unlocked boundary vertex
        allow[:, 1] &= ~bw | (be & ~lw)
        ok &= allow.any(axis=1)
        choice = np.argmin(np.where(allow, cost, np.inf), axis=1)
        remove_u = choice != 1
        r = np.where(remove_u, u, w)
        k = np.where(remove_u, w, u)
        p = opts[np.arange(len(ce)), choice]
        # link condition: common neighbours = 2 (interior edge) or 1 (boundary edge)
        o1, n1 = _gather(T.vv_ptr, T.vv, r)
        o2, n2 = _gather(T.vv_ptr, T.vv, k)
        keys = np.concatenate([o1 * n + n1, o2 * n + n2])
        uk, kc = np.unique(keys, return_counts=True)
        common = np.bincount(uk[kc == 2] // n, minlength=len(ce))
        ok &= common == np.where(be, 1, 2)
        # the one case the vertex link test misses on an edge-manifold mesh: both ends interior of
        # valence 3 is a closed tetrahedron (the faces at u are uwc, ucd, udw, so w's third face is
        # wcd), which a collapse would flatten into two faces on the same three vertices
        valence = np.diff(T.vv_ptr)
        ok &= ~(~bu & ~bw & (valence[u] == 3) & (valence[w] == 3))
        # geometric checks on the faces around r and k
        fo1, ff1 = _gather(T.vf_ptr, T.vf, r)
        fo2, ff2 = _gather(T.vf_ptr, T.vf, k)
        own = np.concatenate([fo1, fo2])
        fcs = np.concatenate([ff1, ff2])
        Fc = F[fcs]
        is_r = Fc == r[own][:, None]
        is_k = Fc == k[own][:, None]
        dying = is_r.any(1) & is_k.any(1)
        # region for the independent set: all vertices of the faces around r and k
        reg_owner = np.repeat(own, 3)
        reg_vert = Fc.ravel()
        surv = ~dying
        so = own[surv]
        Fs = Fc[surv]
        moved = (is_r | is_k)[surv]
        P_old = V[Fs]
        P_new = np.where(moved[:, :, None], p[so][:, None, :], P_old)
        n_old = triangle_normals_unnormalized(P_old[:, 0], P_old[:, 1], P_old[:, 2])
        n_new = triangle_normals_unnormalized(P_new[:, 0], P_new[:, 1], P_new[:, 2])
        a_old = np.linalg.norm(n_old, axis=1)
        a_new = np.linalg.norm(n_new, axis=1)
        cosn = np.einsum("ij,ij->i", n_old, n_new) / np.maximum(a_old * a_new, 1e-300)
        el = np.linalg.norm(V[u] - V[w], axis=1)
        bad = (cosn < normal_cos) | (a_new <= 1e-12 * np.maximum(el[so], 1e-300) ** 2)
        # new edges (from p to the other two vertices) must not exceed `high`
        dist = np.linalg.norm(P_new - p[so][:, None, :], axis=2)
        dist = np.where(moved, 0.0, dist)
        if callable(high):
            hv = high(V)
            lim = np.minimum(hv[k[so]][:, None], hv[Fs])
        else:
            lim = high
        bad |= (dist > lim).any(axis=1)
        badc = np.zeros(len(ce), dtype=bool)
        if max_error is not None:
            # geometric error: the removed vertex (and the kept one, if it moves) must stay within
            # `max_error` of the new fan (prevents collapses that web over crevices or cut tips)
            err = np.full((len(ce), 2), np.inf)
            for col, src in enumerate((V[r], V[k])):
                q = src[so]
                cp = closest_points_on_triangles(q, P_new[:, 0], P_new[:, 1], P_new[:, 2])
                np.minimum.at(err[:, col], so, np.linalg.norm(cp - q, axis=1))
            err[:, 1] = np.where(np.all(p == V[k], axis=1), 0.0, err[:, 1])
            badc |= err.max(axis=1) > max_error
        if min_angle_new is not None:
            amin_new = triangle_corner_angles(P_new[:, 0], P_new[:, 1], P_new[:, 2]).min(axis=1)
            amin_old_all = corner_angles(V, Fc).min(axis=1)
            worst_old = np.full(len(ce), np.inf)
            np.minimum.at(worst_old, own, amin_old_all)
            bad |= amin_new < np.minimum(min_angle_new, worst_old[so])
        badc[so[bad]] = True
        ok &= ~badc
        if not ok.any():
            break
        okidx = np.flatnonzero(ok)
        remap_c = np.full(len(ce), -1, dtype=np.int64)
        remap_c[okidx] = np.arange(len(okidx))
        keep_pair = ok[reg_owner]
        win_sub = _luby(_ranks(ce[okidx], prio[okidx]), remap_c[reg_owner[keep_pair]], reg_vert[keep_pair], n)
        win = okidx[win_sub]
        if len(win) == 0:
            break
        vmap = np.arange(n)
        vmap[r[win]] = k[win]
        V = V.copy()
        V[k[win]] = p[win]
        F = vmap[F]
        degenerate = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
        F = F[~degenerate]
        V, F, flags = drop_unreferenced(V, F, flags)
        total += len(win)
    return V, F, flags, total


def _ruling_alignment_gain(R, a, b, c, d, V):
    """``(k,)``: |ê_cd · r| − |ê_ab · r| for the quads (a, b, c, d), r the mean of the unit directions
    ``R`` at the four corners, each turned to agree with ``R[a]`` (they are axes, not vectors)."""
    r = R[a].copy()
    for x in (b, c, d):
        s = np.where(np.einsum("ij,ij->i", R[x], R[a]) < 0, -1.0, 1.0)
        r += s[:, None] * R[x]
    r /= np.maximum(np.linalg.norm(r, axis=1), 1e-300)[:, None]

    def along(p, q):
        e = V[q] - V[p]
        return np.abs(np.einsum("ij,ij->i", e, r)) / np.maximum(np.linalg.norm(e, axis=1), 1e-300)

    return along(c, d) - along(a, b)


def flip_edges(V, F, mode="valence", normal_cos=math.cos(math.radians(40)), rounds=20, min_angle_keep=math.radians(25),
               max_dihedral_cos=math.cos(math.radians(30)), max_error=None, edge_filter=None, ruling=None,
               margin=0.0):
    """Batched edge flips of interior edges; returns ``(F, number of flips)`` (``V`` is not moved).

    ``mode="valence"`` (Botsch–Kobbelt): flip where ``Σ (valence − target)²`` over the four
    vertices drops (target 6 inside, 4 on the boundary) and the smallest angle of the two new faces
    is at least ``min(old smallest, min_angle_keep)``; ``mode="delaunay"``: flip where the two
    angles opposite the edge sum to more than π; ``mode="ruling"``: flip edge ab of the quad
    (a, b, c, d) to cd where ``|ê_cd · r| − |ê_ab · r| > margin``, r the sign-aligned mean over the
    four vertices of ``ruling(V, F) (n,3)`` (unit directions, sign arbitrary, re-evaluated every
    round), with the angle rule of "valence". Always: never across a crease (normals of the two
    faces at a cosine below ``max_dihedral_cos``), the new faces non-degenerate and within
    ``normal_cos`` of the mean normal of the old ones, and, with ``max_error``, the old edge's
    midpoint within ``max_error`` of the new faces. ``edge_filter(V, F, T) -> (ne,) bool``
    restricts the candidates. Each of up to ``rounds`` rounds flips an independent set (no shared
    vertex), best gain first.
    """
    total = 0
    for _ in range(rounds):
        n = len(V)
        T = edge_topology(F, n)
        inner = ~T.bedge
        if edge_filter is not None:
            inner &= edge_filter(V, F, T)
        inner = np.flatnonzero(inner)
        if len(inner) == 0:
            break
        f1, f2 = T.ef[inner, 0], T.ef[inner, 1]
        i1, i2 = T.ec[inner, 0], T.ec[inner, 1]
        c = F[f1, i1]
        a = F[f1, (i1 + 1) % 3]
        b = F[f1, (i1 + 2) % 3]
        d = F[f2, i2]
        ok = (c != d) & ~T.has_edge(c, d)
        val = T.valence
        ok &= (val[a] > 3) & (val[b] > 3)
        Pa, Pb, Pc, Pd = V[a], V[b], V[c], V[d]
        # corner angles of the two faces of the edge, starting at the corners opposite it
        th1, th2 = triangle_corner_angles(Pc, Pa, Pb), triangle_corner_angles(Pd, Pb, Pa)
        if mode == "ruling":
            gain = _ruling_alignment_gain(ruling(V, F), a, b, c, d, V) - margin
            ok &= gain > 0
        elif mode == "valence":
            tgt = np.where(T.bvert, 4, 6)
            dev = lambda x, dx: (val[x] + dx - tgt[x]) ** 2  # noqa: E731
            before = dev(a, 0) + dev(b, 0) + dev(c, 0) + dev(d, 0)
            after = dev(a, -1) + dev(b, -1) + dev(c, 1) + dev(d, 1)
            gain = (before - after).astype(np.float64)
            ok &= gain > 0
        else:
            gain = th1[:, 0] + th2[:, 0] - math.pi
            ok &= gain > 1e-9
        # geometry: new faces (a,d,c) and (d,b,c) must keep the orientation and not be degenerate
        n1 = triangle_normals_unnormalized(Pa, Pb, Pc)
        n2 = triangle_normals_unnormalized(Pb, Pa, Pd)
        navg = n1 / np.maximum(np.linalg.norm(n1, axis=1), 1e-300)[:, None] + n2 / np.maximum(
            np.linalg.norm(n2, axis=1), 1e-300)[:, None]
        navg /= np.maximum(np.linalg.norm(navg, axis=1), 1e-300)[:, None]
        if max_error is not None:
            # the old edge must stay close to the new surface (flips change the geometry)
            mid = 0.5 * (Pa + Pb)
            e1 = np.linalg.norm(closest_points_on_triangles(mid, Pa, Pd, Pc) - mid, axis=1)
            e2 = np.linalg.norm(closest_points_on_triangles(mid, Pd, Pb, Pc) - mid, axis=1)
            ok &= np.minimum(e1, e2) <= max_error
        # never flip across a crease (the flip would cut it)
        ok &= np.einsum("ij,ij->i", n1, n2) >= max_dihedral_cos * np.linalg.norm(n1, axis=1) * np.linalg.norm(n2, axis=1)
        m1 = triangle_normals_unnormalized(Pa, Pd, Pc)
        m2 = triangle_normals_unnormalized(Pd, Pb, Pc)
        for mm in (m1, m2):
            ln = np.linalg.norm(mm, axis=1)
            ok &= np.einsum("ij,ij->i", mm, navg) > normal_cos * np.maximum(ln, 1e-300)
            ok &= ln > 0
        if mode in ("valence", "ruling"):
            old_min = np.minimum(th1.min(axis=1), th2.min(axis=1))
            new_min = np.minimum(triangle_corner_angles(Pa, Pd, Pc).min(axis=1),
                                 triangle_corner_angles(Pd, Pb, Pc).min(axis=1))
            ok &= new_min >= np.minimum(old_min, min_angle_keep)
        cand = np.flatnonzero(ok)
        if len(cand) == 0:
            break
        owner = np.repeat(np.arange(len(cand)), 4)
        region = np.stack([a[cand], b[cand], c[cand], d[cand]], 1).ravel()
        win_sub = _luby(_ranks(inner[cand], -gain[cand]), owner, region, n)
        w = cand[win_sub]
        if len(w) == 0:
            break
        F = F.copy()
        F[f1[w]] = np.stack([a[w], d[w], c[w]], 1)
        F[f2[w]] = np.stack([d[w], b[w], c[w]], 1)
        total += len(w)
    return F, total
