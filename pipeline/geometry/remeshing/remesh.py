"""Coarsening core: quadric decimation, isotropic remeshing and sliver clean-up.

Conventions (DESIGN.md): ``V (n,3) float64``, ``F (m,3) int64``, counter-clockwise = outward.

All local operators work on plain ``(V, F)`` arrays and rebuild the edge topology (one
``np.unique`` over the half-edges) at the start of every batch:

* **split** — every edge longer than ``4/3 L`` is split at its midpoint at once; each face is
  re-triangulated by a template chosen from the number of its split edges (1 → 2 faces,
  2 → 3 faces with the shorter quad diagonal, 3 → 4 faces).
* **collapse** — edges shorter than ``4/5 L`` are validated in a batch (link condition, no new
  edge longer than ``4/3 L``, no flipped/degenerate face, boundary rules, optionally a bound on
  the surface change) and placed at the endpoint or midpoint of least quadric error (so tips and
  creases are not eroded). An independent set
  is chosen Luby-style: a candidate wins when it has the highest priority (shortest edge) among
  all candidates whose region (the vertices of the faces around both endpoints) meets its own.
  Winners have disjoint regions, so their checks stay valid when all are applied at once.
* **flip** — interior edges whose flip lowers ``Σ (valence − target)²`` (target 6 inside, 4 on the
  boundary) or, in clean-up, non-Delaunay edges (opposite angles summing to more than π) are
  flipped in batches whose winners share no vertex.
* **relax** — tangential area-weighted centroid smoothing (boundary vertices slide along the
  boundary, corners are fixed), followed by exact projection onto the reference surface (interior
  vertices) or the reference boundary polyline (boundary vertices), see
  :mod:`pipeline.geometry.core.distance`.

Collapses use the link condition and never merge two boundary vertices across an interior edge, and
boundary loops of three edges are never shortened, so genus and boundary loop count are invariant
under every operator; :func:`coarsen_mesh` verifies both at the end.

Edge lengths may vary in space (:class:`SizingField`), which :func:`coarsen_mesh` uses to refine
where the coarse surface is too far from the input (error-driven, a few passes).

Python-level loops run over batches (rounds) of operations and over boundary loops (corner
detection, decimation guards), never over vertices or faces.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.distance import MeshDistance, SegmentDistance
from pipeline.geometry.core.quantities import (corner_angles, face_normals_unnormalized, triangle_corner_angles,
                                               triangle_normals_unnormalized)
from pipeline.geometry.core.report import mesh_report
from pipeline.geometry.core.topology import graph_components, topology_signature, vertex_incidence

__all__ = [
    "edge_length_for_face_count",
    "decimate_quadric",
    "isotropic_remesh",
    "SizingField",
    "clean_slivers",
    "coarsen_mesh",
]

_HIGH = 4.0 / 3.0
_LOW = 4.0 / 5.0


# ---------------------------------------------------------------------------------------------
# topology (private, rebuilt per batch)
# ---------------------------------------------------------------------------------------------


def _gather(ptr: np.ndarray, data: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ragged gather: for each ``keys[j]`` its CSR entries; returns ``(owner j, entries)``."""
    cnt = ptr[keys + 1] - ptr[keys]
    owner = np.repeat(np.arange(len(keys), dtype=np.int64), cnt)
    off = np.arange(len(owner), dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    return owner, data[np.repeat(ptr[keys], cnt) + off]


class _Topo:
    """Edge topology of a manifold triangle mesh."""

    def __init__(self, F: np.ndarray, n: int):
        m = len(F)
        self.n, self.m = n, m
        a = F[:, [1, 2, 0]].ravel()
        b = F[:, [2, 0, 1]].ravel()
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        key = lo * n + hi
        ukey, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        if len(cnt) and cnt.max() > 2:
            raise ValueError("non-manifold edge in remeshing input")
        self.ukey = ukey
        self.E = np.stack([ukey // n, ukey % n], axis=1)
        self.fe = inv.reshape(m, 3)
        self.ecount = cnt
        ne = len(ukey)
        order = np.argsort(inv, kind="stable")
        start = np.cumsum(cnt) - cnt
        h0 = order[start]
        h1 = np.where(cnt == 2, order[np.minimum(start + 1, len(order) - 1)], -1)
        self.ef = np.stack([h0 // 3, np.where(h1 >= 0, h1 // 3, -1)], axis=1)
        self.ec = np.stack([h0 % 3, np.where(h1 >= 0, h1 % 3, -1)], axis=1)  # corner opposite
        self.bedge = cnt == 1
        self.bvert = np.zeros(n, dtype=bool)
        self.bvert[self.E[self.bedge].ravel()] = True
        self.valence = np.bincount(self.E.ravel(), minlength=n)
        self.vf_ptr, self.vf = vertex_incidence(F, n)
        EE = np.concatenate([self.E, self.E[:, ::-1]])
        order = np.argsort(EE[:, 0], kind="stable")
        self.vv_ptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(EE[:, 0], minlength=n), out=self.vv_ptr[1:])
        self.vv = EE[order, 1]
        self._ne = ne

    def has_edge(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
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


def _compact(V: np.ndarray, F: np.ndarray, flags: np.ndarray):
    """Drop unreferenced vertices (keeps vertex order, hence deterministic)."""
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return V[used], remap[F], flags[used]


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


# ---------------------------------------------------------------------------------------------
# local operators
# ---------------------------------------------------------------------------------------------


def _split_long(V, F, flags, high):
    """Split every edge longer than ``high`` at its midpoint (one batch, templates per face)."""
    T = _Topo(F, len(V))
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


def _collapse_pass(V, F, flags, cand_mask_fn, high, normal_cos=0.2, min_angle_new=None, rounds=50,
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
        T = _Topo(F, n)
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
            from pipeline.geometry.core.distance import closest_points_on_triangles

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
        V, F, flags = _compact(V, F, flags)
        total += len(win)
    return V, F, flags, total


def _flip_pass(V, F, mode="valence", normal_cos=math.cos(math.radians(40)), rounds=20, min_angle_keep=math.radians(25),
               max_dihedral_cos=math.cos(math.radians(30)), max_error=None, edge_filter=None):
    """Batched edge flips; ``mode`` = ``"valence"`` (Botsch–Kobbelt) or ``"delaunay"``."""
    total = 0
    for _ in range(rounds):
        n = len(V)
        T = _Topo(F, n)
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
        if mode == "valence":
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
            from pipeline.geometry.core.distance import closest_points_on_triangles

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
        if mode == "valence":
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


# ---------------------------------------------------------------------------------------------
# boundary, relaxation, projection
# ---------------------------------------------------------------------------------------------


def _boundary_halfedges(F: np.ndarray, T: _Topo) -> np.ndarray:
    """Boundary edges as oriented ``(src, dst)`` rows (face orientation)."""
    be = np.flatnonzero(T.bedge)
    f = T.ef[be, 0]
    i = T.ec[be, 0]
    return np.stack([F[f, (i + 1) % 3], F[f, (i + 2) % 3]], 1)


def _boundary_corners(V: np.ndarray, F: np.ndarray, scale: float, angle_deg: float) -> np.ndarray:
    """Boundary vertices that are corners at length scale ``scale``.

    The turning angle of a boundary vertex is measured between the chords to the boundary points
    at arc length ``scale`` before and after it (so scan noise below ``scale`` is ignored); a
    corner is a vertex whose turning angle exceeds ``angle_deg`` and is the largest within arc
    length ``scale`` on either side and turns by more than twice the loop's median turning angle
    (a small round hole turns strongly everywhere and has no corners). Returns vertex indices.
    """
    from pipeline.geometry.core.topology import boundary_loops

    out = []
    for loop in boundary_loops(F):
        P = V[loop]
        nl = len(loop)
        seg = np.linalg.norm(np.roll(P, -1, 0) - P, axis=1)
        per = seg.sum()
        if nl < 3 or per <= 0:
            continue
        s = np.concatenate([[0.0], np.cumsum(seg)])  # arc length at loop[i], s[nl] = per
        sc = min(scale, per / 3.0)

        def at(t):
            t = np.mod(t, per)
            j = np.clip(np.searchsorted(s, t, side="right") - 1, 0, nl - 1)
            lam = (t - s[j]) / np.maximum(seg[j], 1e-300)
            return P[j] + lam[:, None] * (P[(j + 1) % nl] - P[j])

        prev = at(s[:nl] - sc)
        nxt = at(s[:nl] + sc)
        a = P - prev
        b = nxt - P
        cosang = np.einsum("ij,ij->i", a, b) / np.maximum(
            np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        turn = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        # a corner turns much more than the loop does on average at this scale (a small round hole
        # turns by a lot everywhere and has no corners)
        cand = np.flatnonzero((turn > angle_deg) & (turn > 2.0 * np.median(turn)))
        # non-maximum suppression within +-scale (loops are short: this Python loop runs over the
        # few corner candidates of one loop, not over mesh vertices)
        keep = []
        for j in cand[np.lexsort((cand, -turn[cand]))].tolist():
            dj = np.abs(s[:nl][keep] - s[j]) if keep else np.zeros(0)
            dj = np.minimum(dj, per - dj)
            if not keep or dj.min() > sc:
                keep.append(j)
        out.extend(loop[keep].tolist())
    return np.asarray(sorted(out), dtype=np.int64)


def _relax(V, F, flags, T, lam=1.0, feature_deg=40.0):
    """Tangential area-weighted centroid relaxation (interior) / along-boundary relaxation."""
    n = len(V)
    P = V[F]
    fn = face_normals_unnormalized(V, F)
    fa = 0.5 * np.linalg.norm(fn, axis=1)
    cen = P.mean(axis=1)
    w = np.bincount(F.ravel(), weights=np.repeat(fa, 3), minlength=n)
    q = np.stack([np.bincount(F.ravel(), weights=np.repeat(fa * cen[:, k], 3), minlength=n) for k in range(3)], 1)
    q /= np.maximum(w, 1e-300)[:, None]
    vn = np.stack([np.bincount(F.ravel(), weights=np.repeat(fn[:, k], 3), minlength=n) for k in range(3)], 1)
    vn /= np.maximum(np.linalg.norm(vn, axis=1), 1e-300)[:, None]
    d = q - V
    d -= np.einsum("ij,ij->i", d, vn)[:, None] * vn
    # damp the step on creases, rims and tips (large spread of the face normals around the
    # vertex): sliding there and re-projecting erodes thin features (bunny ears)
    fu = fn / np.maximum(np.linalg.norm(fn, axis=1), 1e-300)[:, None]
    cdev = np.ones(n)
    np.minimum.at(cdev, F.ravel(), np.einsum("ij,ij->i", np.repeat(fu, 3, axis=0), vn[F.ravel()]))
    c_lo, c_hi = math.cos(math.radians(feature_deg)), math.cos(math.radians(0.5 * feature_deg))
    damp = np.clip((cdev - c_lo) / (c_hi - c_lo), 0.0, 1.0)
    Vn = V + (lam * damp)[:, None] * d
    # boundary: move towards the midpoint of the two boundary neighbours, along the tangent
    H = _boundary_halfedges(F, T)
    if len(H):
        nxt = np.full(n, -1)
        prv = np.full(n, -1)
        nxt[H[:, 0]] = H[:, 1]
        prv[H[:, 1]] = H[:, 0]
        b = np.flatnonzero(T.bvert)
        b = b[(nxt[b] >= 0) & (prv[b] >= 0)]
        t = V[nxt[b]] - V[prv[b]]
        t /= np.maximum(np.linalg.norm(t, axis=1), 1e-300)[:, None]
        db = 0.5 * (V[nxt[b]] + V[prv[b]]) - V[b]
        Vn[b] = V[b] + lam * np.einsum("ij,ij->i", db, t)[:, None] * t
    lock = flags.astype(bool)
    Vn[lock] = V[lock]
    return Vn


class _Reference:
    """Reference surface and boundary for projection."""

    def __init__(self, V0, F0):
        self.V0, self.F0 = V0, F0
        self.surf = MeshDistance(V0, F0)
        from pipeline.geometry.core.topology import boundary_edges

        B = boundary_edges(F0)
        self.bd = SegmentDistance(V0, B) if len(B) else None

    def project(self, V, bvert, flags):
        out = V.copy()
        inner = np.flatnonzero(~bvert)
        if len(inner):
            out[inner] = self.surf.query(V[inner])[0]
        bd = np.flatnonzero(bvert & ~flags.astype(bool))
        if len(bd) and self.bd is not None:
            out[bd] = self.bd.query(V[bd])[0]
        return out


def _safe_move(V_old, V_new, F, cos_min=0.0, fallback=None, max_rounds=8):
    """Move vertices to ``V_new`` except where a face normal would turn by more than
    ``acos(cos_min)``. The vertices of such faces step back through a short list of candidate
    positions: ``fallback`` (e.g. the projection of the unrelaxed position), then points at 1/2 and
    1/4 of the way from ``V_old`` to it (a vertex far off the reference, e.g. on a triangle that
    bridges a crevice, thus descends over the iterations instead of staying put), then ``V_old``."""
    n_old = face_normals_unnormalized(V_old, F)
    V_old = np.asarray(V_old)
    fb = V_new if fallback is None else fallback
    cands = [V_new, fb, 0.5 * (V_old + fb), 0.75 * V_old + 0.25 * fb, V_old]
    stage = np.zeros(len(V_old), dtype=np.int64)
    Vn = V_new.copy()
    la = np.linalg.norm(n_old, axis=1)
    for _ in range(max_rounds):
        n_new = face_normals_unnormalized(Vn, F)
        c = np.einsum("ij,ij->i", n_old, n_new)
        bad = c <= cos_min * la * np.linalg.norm(n_new, axis=1)
        if not bad.any():
            break
        vb = np.unique(F[bad].ravel())
        stage[vb] = np.minimum(stage[vb] + 1, len(cands) - 1)
        for s_ in range(1, len(cands)):
            sel = vb[stage[vb] == s_]
            Vn[sel] = cands[s_][sel]
    else:
        n_new = face_normals_unnormalized(Vn, F)
        bad = np.einsum("ij,ij->i", n_old, n_new) <= cos_min * la * np.linalg.norm(n_new, axis=1)
        if bad.any():
            vb = np.unique(F[bad].ravel())
            Vn[vb] = V_old[vb]
    return Vn


def _assign_corners(V, F, T, corners_xyz):
    """Flag (and snap) the boundary vertex nearest to each reference corner position."""
    flags = np.zeros(len(V), dtype=np.int8)
    if corners_xyz is None or len(corners_xyz) == 0:
        return V, flags
    from scipy.spatial import cKDTree

    b = np.flatnonzero(T.bvert)
    if len(b) == 0:
        return V, flags
    _, j = cKDTree(V[b]).query(corners_xyz)
    V = V.copy()
    V[b[j]] = corners_xyz
    flags[b[j]] = 1
    return V, flags


# ---------------------------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------------------------


def edge_length_for_face_count(area: float, faces: int) -> float:
    """Edge length ``L`` of an equilateral mesh with ``faces`` triangles on area ``A``:
    ``faces ≈ 4A / (√3 L²)``  ⇒  ``L = sqrt(4A / (√3 faces))``."""
    return math.sqrt(4.0 * area / (math.sqrt(3.0) * max(int(faces), 1)))


def _decimate_by_collapse(V, F, target_faces):
    """Boundary-aware fallback decimation: batched shortest-edge collapses with a growing length
    threshold until about ``target_faces`` remain. Boundary edges collapse only along the boundary,
    loops of three edges are kept, the link condition keeps the topology."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    flags = np.zeros(len(V), dtype=np.int8)
    area = 0.5 * np.linalg.norm(face_normals_unnormalized(V, F), axis=1).sum()
    L = edge_length_for_face_count(area, target_faces)
    T = _Topo(F, len(V))
    l0 = float(np.median(np.linalg.norm(V[T.E[:, 0]] - V[T.E[:, 1]], axis=1)))
    lens = np.geomspace(max(l0, 1e-12) * 1.5, L, num=max(2, int(np.ceil(np.log(max(L / l0, 1.0001)) / np.log(1.6))) + 1))
    for Lk in lens:
        def fn(V_, F_, T_, Lk=Lk):
            el = np.linalg.norm(V_[T_.E[:, 0]] - V_[T_.E[:, 1]], axis=1)
            stop = len(F_) <= target_faces
            return (el < _LOW * Lk) & (not stop), el

        V, F, flags, _ = _collapse_pass(V, F, flags, fn, high=_HIGH * Lk, rounds=30)
        if len(F) <= target_faces:
            break
    return V, F


def decimate_quadric(V, F, target_faces: int, return_method: bool = False):
    """Quadric-error decimation to about ``target_faces`` faces (fast_simplification), verified.

    The output of the library is accepted only if it is manifold, consistently oriented (it is
    re-oriented if needed) and keeps the number of boundary loops, components and the genus of the
    input. Otherwise (the library freely collapses small boundary loops, e.g. the holes of the
    Stanford bunny), the decimation is repeated with every boundary loop closed by a tall cone
    (the quadrics of the steep cone faces make collapsing a loop expensive; the cones are cut
    off again afterwards), at the target and, if the library then leaves a pinched vertex, at
    1.25–8 × the target (the remesher's collapses reach the target from there). If all of that fails, a
    boundary-aware decimation by batched shortest-edge collapses (:func:`_decimate_by_collapse`,
    slower) is used. A closed mesh is retried unguarded at the same larger budgets. Returns
    ``(V, F)``, or ``(V, F, method)`` with ``return_method=True``, ``method`` one of ``"none"``,
    ``"quadric"``, ``"quadric x<factor>"``, ``"quadric_guarded x<factor>"``, ``"collapse"``
    (followed by `` after <Exception>`` if the library raised).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= target_faces:
        return (V.copy(), F.copy(), "none") if return_method else (V.copy(), F.copy())
    sig_in = topology_signature(F, len(V))
    factors = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0, 5.0, 6.5, 8.0)
    if sig_in[2] > 0:  # boundary loops: the plain library once, then guarded
        attempts = [(False, 1.0)] + [(True, f) for f in factors]
    else:
        attempts = [(False, f) for f in factors]
    failure = ""
    for guarded, factor in attempts:
        goal = int(round(target_faces * factor))
        if goal >= len(F):
            break
        try:
            res = _fast_simplify(V, F, goal, guarded)
        except Exception as exc:  # library failure -> next strategy (reported in `method`)
            res = None
            failure = f" after {type(exc).__name__}"
        if res is None:
            continue
        Vd, Fd = res
        sig = topology_signature(Fd, len(Vd)) if len(Fd) else None
        if sig is not None and sig[0] and not sig[1]:
            from pipeline.geometry.core.topology import orient_consistently

            Fd, _ = orient_consistently(Fd)
            sig = topology_signature(Fd, len(Vd))
        if sig is not None and sig == sig_in and _same_orientation(V, F, Vd, Fd):
            method = f"quadric_guarded x{factor:g}" if guarded else (
                "quadric" if factor == 1.0 else f"quadric x{factor:g}")
            return (Vd, Fd, method) if return_method else (Vd, Fd)
    Vd, Fd = _decimate_by_collapse(V, F, target_faces)
    return (Vd, Fd, "collapse" + failure) if return_method else (Vd, Fd)


def _same_orientation(V, F, Vd, Fd) -> bool:
    """The decimated mesh faces the same way as the input: the area vectors near matching points
    agree (checked on the summed area-weighted normal against the input's, sampled by proximity)."""
    n_in = face_normals_unnormalized(V, F)
    n_out = face_normals_unnormalized(Vd, Fd)
    c_out = Vd[Fd].mean(axis=1)
    _, _, fi = MeshDistance(V, F).query(c_out)
    return float(np.einsum("ij,ij->", n_in[fi] / np.maximum(np.linalg.norm(n_in[fi], axis=1), 1e-300)[:, None],
                           n_out)) > 0


def _fast_simplify(V, F, target_faces, guarded):
    """fast_simplification; with ``guarded`` every boundary loop is first closed by a tall cone
    (apex far along the loop's normal) so that the quadrics make collapsing the loop expensive;
    the cones are removed again afterwards (their apex stars are the caps)."""
    import fast_simplification
    from pipeline.geometry.core.topology import boundary_loops

    n = len(V)
    Vw, Fw = V, F
    apex_pos = np.zeros((0, 3))
    if guarded:
        loops = boundary_loops(F)
        if not loops:
            return None
        extra_v, extra_f = [], []
        for j, lp in enumerate(loops):
            P = V[lp]
            c = P.mean(axis=0)
            # loop normal from the polygon area vector (points out of the surface through the hole)
            av = 0.5 * np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)
            per = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1).sum()
            nrm = av / max(np.linalg.norm(av), 1e-300)
            apex = n + j
            extra_v.append(c - nrm * per)
            # boundary half-edges run lp[i] -> lp[i+1] in their faces; the cap must traverse them
            # backwards to be consistently oriented
            extra_f.append(np.stack([np.roll(lp, -1), lp, np.full(len(lp), apex)], 1))
        apex_pos = np.asarray(extra_v)
        Vw = np.concatenate([V, apex_pos])
        Fw = np.concatenate([F] + extra_f)
    ncap = len(Fw) - len(F)
    goal = target_faces + ncap
    # the library needs writable C-contiguous arrays (artifacts hold read-only ones)
    Vw = np.array(Vw, dtype=np.float64, order="C", copy=True)
    Fw = np.array(Fw, dtype=np.int64, order="C", copy=True)
    Vd, Fd = fast_simplification.simplify(Vw, Fw, target_reduction=1.0 - goal / len(Fw))
    Vd = np.asarray(Vd, dtype=np.float64)
    Fd = np.asarray(Fd, dtype=np.int64)
    Fd = Fd[(Fd[:, 0] != Fd[:, 1]) & (Fd[:, 1] != Fd[:, 2]) & (Fd[:, 2] != Fd[:, 0])]
    if guarded:
        from scipy.spatial import cKDTree

        d, j = cKDTree(Vd).query(apex_pos)
        scale = np.linalg.norm(V.max(0) - V.min(0))
        if np.any(d > 1e-9 * scale) or len(np.unique(j)) != len(j):
            return None
        Fd = Fd[~np.isin(Fd, j).any(axis=1)]
    Vd, Fd, _ = _compact(Vd, Fd, np.zeros(len(Vd)))
    return Vd, Fd


class SizingField:
    """Target edge length ``h(x) = min(L, min_s (h_s + g |x - x_s|))``: uniform ``L`` with refined
    spots ``(x_s, h_s)`` and gradation ``g`` (edge length grows by at most ``g`` per unit distance)."""

    def __init__(self, L: float, points=None, sizes=None, gradation: float = 0.35):
        self.L = float(L)
        self.g = float(gradation)
        self.points = np.zeros((0, 3)) if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.sizes = np.zeros(0) if sizes is None else np.minimum(np.asarray(sizes, dtype=np.float64), self.L)
        self._tree = None

    def refined(self, points, sizes) -> "SizingField":
        return SizingField(self.L, np.concatenate([self.points, points]), np.concatenate([self.sizes, sizes]), self.g)

    def scaled(self, factor: float) -> "SizingField":
        return SizingField(self.L * factor, self.points, self.sizes * factor, self.g)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        h = np.full(len(X), self.L)
        if len(self.points) == 0 or len(X) == 0:
            return h
        from scipy.spatial import cKDTree

        if self._tree is None:
            self._tree = cKDTree(self.points)
        radius = (self.L - self.sizes.min()) / self.g
        D = cKDTree(X).sparse_distance_matrix(self._tree, radius, output_type="coo_matrix")
        if D.nnz:
            val = self.sizes[D.col] + self.g * D.data
            np.minimum.at(h, D.row, val)
        # exact zero distances are dropped by the sparse matrix: handle coincident points
        d0, j0 = self._tree.query(X)
        z = d0 == 0
        h[z] = np.minimum(h[z], self.sizes[j0[z]])
        return h


def isotropic_remesh(V, F, target_length, iterations: int = 8, reference=None, corner_angle: float = 50.0,
                     corners=None, max_error=None):
    """Botsch–Kobbelt isotropic remeshing at edge length ``L = target_length``.

    Each iteration: split edges > 4/3 L; collapse edges < 4/5 L (without creating edges > 4/3 L,
    flipped faces or topology changes; boundary edges only along the boundary; corners kept);
    flip edges towards valence 6 (4 on the boundary); tangential area-weighted relaxation;
    projection onto ``reference = (V0, F0)`` (default: the input), boundary vertices onto the
    reference boundary curve. ``target_length`` is a float or a :class:`SizingField` (adaptive
    ``L(x)``, compared per edge at the mean of its endpoints). ``corners``: optional ``(c,3)``
    corner positions on the reference boundary (default: detected at scale L with turning angle
    > ``corner_angle`` degrees); corner vertices are never removed or moved. ``max_error``
    (absolute length, optional) additionally rejects collapses and flips that move the surface by
    more than that (distance of the removed vertex / old edge to the new faces). Returns ``(V, F)``.
    """
    V = np.asarray(V, dtype=np.float64).copy()
    F = np.asarray(F, dtype=np.int64).copy()
    prebuilt = isinstance(reference, _Reference)  # internal: trees shared between calls
    if prebuilt:
        V0, F0 = reference.V0, reference.F0
    elif reference is None:
        V0, F0 = V.copy(), F.copy()
    else:
        V0, F0 = np.asarray(reference[0], float), np.asarray(reference[1], np.int64)
    size = target_length if isinstance(target_length, SizingField) else SizingField(float(target_length))
    if corners is None:
        ci = _boundary_corners(V0, F0, size.L, corner_angle)
        corners = V0[ci]
    ref = reference if prebuilt else _Reference(V0, F0)
    V, F, flags = _compact(V, F, np.zeros(len(V), dtype=np.int8))
    V, flags = _assign_corners(V, F, _Topo(F, len(V)), corners)

    def high(Vx):
        return _HIGH * size(Vx)

    def short(Vx, Fx, T):
        el = np.linalg.norm(Vx[T.E[:, 0]] - Vx[T.E[:, 1]], axis=1)
        h = size(Vx)
        return el < _LOW * 0.5 * (h[T.E[:, 0]] + h[T.E[:, 1]]), el

    for _ in range(int(iterations)):
        for _s in range(3):
            V, F, flags, ns = _split_long(V, F, flags, high(V))
            if ns == 0:
                break
        V, F, flags, _ = _collapse_pass(V, F, flags, short, high=high, rounds=20, max_error=max_error)
        F, _ = _flip_pass(V, F, mode="valence", max_error=max_error)
        T = _Topo(F, len(V))
        Vr = _relax(V, F, flags, T)
        Vp = ref.project(Vr, T.bvert, flags)
        V = _safe_move(V, Vp, F, fallback=ref.project(V, T.bvert, flags))
    return V, F


def clean_slivers(V, F, min_angle_deg: float = 20.0, rounds: int = 6, max_length=None, max_error=None,
                  reference=None):
    """Remove slivers (faces with an angle below ``min_angle_deg``) locally: Delaunay flips of
    the edges of those faces, then collapses of their shortest edge (never producing a smaller
    angle than the threshold or the faces it replaces, a flipped face, an edge longer than
    ``max_length``, a surface change above ``max_error`` or a topology change), then (with a
    ``reference = (V0, F0)`` surface) a guarded tangential relaxation of their vertices,
    projected back onto the reference. Never splits (never refines) and leaves a mesh without
    slivers untouched. Returns ``(V, F)``."""
    V = np.asarray(V, dtype=np.float64).copy()
    F = np.asarray(F, dtype=np.int64).copy()
    thr = math.radians(min_angle_deg)
    flags = np.zeros(len(V), dtype=np.int8)
    if reference is not None and not isinstance(reference, _Reference):
        reference = _Reference(np.asarray(reference[0], float), np.asarray(reference[1], np.int64))
    if max_length is None:
        T = _Topo(F, len(V))
        max_length = 2.0 * float(np.linalg.norm(V[T.E[:, 0]] - V[T.E[:, 1]], axis=1).max())

    def bad_edges(V_, F_, T_):
        badf = corner_angles(V_, F_).min(axis=1) < thr
        mask = np.zeros(len(T_.E), dtype=bool)
        mask[T_.fe[badf].ravel()] = True
        return mask

    def shortest_of_bad(V_, F_, T_):
        ang_ = corner_angles(V_, F_)
        badf = np.flatnonzero(ang_.min(axis=1) < thr)
        el = np.linalg.norm(V_[T_.E[:, 0]] - V_[T_.E[:, 1]], axis=1)
        mask = np.zeros(len(T_.E), dtype=bool)
        # the two shorter edges of a bad face (all but the one opposite its largest angle): the
        # shortest for needles, either for caps (whose long edge may lie across a crease)
        big = np.argmax(ang_[badf], axis=1)
        for off in (1, 2):
            mask[T_.fe[badf, (big + off) % 3]] = True
        return mask, el

    for _ in range(rounds):
        if not (corner_angles(V, F).min(axis=1) < thr).any():
            break
        F, nf = _flip_pass(V, F, mode="delaunay", edge_filter=bad_edges, max_error=max_error,
                           max_dihedral_cos=math.cos(math.radians(40)))
        V, F, flags, nc = _collapse_pass(V, F, flags, shortest_of_bad, high=max_length, min_angle_new=thr,
                                         rounds=10, normal_cos=0.5, max_error=max_error)
        nm = 0
        if reference is not None:
            V, nm = _smooth_slivers(V, F, thr, reference)
        if nf == 0 and nc == 0 and nm == 0:
            break
    return V, F


def _smooth_slivers(V, F, thr, ref, tries=6):
    """Tangential relaxation (+ projection onto ``ref``) of the vertices of faces with an angle
    below ``thr``; a vertex keeps its move only if no face around it flips or ends with a smaller
    angle than ``min(thr, before)``. Returns ``(V, number of vertices moved)``."""
    T = _Topo(F, len(V))
    amin = corner_angles(V, F).min(axis=1)
    bad = amin < thr
    if not bad.any():
        return V, 0
    flags = np.zeros(len(V), dtype=np.int8)
    cand = np.zeros(len(V), dtype=bool)
    cand[F[bad].ravel()] = True
    Vr = ref.project(_relax(V, F, flags, T), T.bvert, flags)
    Vn = V.copy()
    Vn[cand] = Vr[cand]
    n_old = face_normals_unnormalized(V, F)
    moved = cand.copy()
    for _ in range(tries):
        n_new = face_normals_unnormalized(Vn, F)
        a_new = corner_angles(Vn, F).min(axis=1)
        worse = (np.einsum("ij,ij->i", n_old, n_new) <= 0.5 * np.linalg.norm(n_old, axis=1) * np.linalg.norm(n_new, axis=1)) | (
            a_new < np.minimum(thr, amin) - 1e-12)
        worse &= moved[F].any(axis=1)
        if not worse.any():
            break
        back = np.unique(F[worse].ravel())
        back = back[moved[back]]
        Vn[back] = V[back]
        moved[back] = False
    else:
        moved[:] = False
        Vn = V.copy()
    return Vn, int(moved.sum())


def coarsen_mesh(V, F, target_faces=None, target_edge_length=None, iterations: int = 8, rng_seed: int = 0,
                 error_tolerance: float = 0.006, refine_passes: int = 3, sliver_angle: float = 21.0):
    """Coarsen a triangle mesh to about ``target_faces`` faces (or edge length ``target_edge_length``).

    1. quadric decimation to the target (:func:`decimate_quadric`: verified, boundary-safe);
    2. isotropic remeshing (:func:`isotropic_remesh`) at ``L = sqrt(4A / (√3 N))`` (A = area,
       N = target faces: an equilateral mesh with edge L has ``≈ 4A / (√3 L²)`` faces), projected
       onto the input surface; collapses/flips never move the surface by more than
       ``max(error_tolerance · diag, 0.2 L)``;
    3. up to ``refine_passes`` error-driven passes: where input vertices are farther than
       ``error_tolerance · diag`` (bounding-box diagonal) from the result, the sizing field is
       refined (:class:`SizingField`) and globally rescaled so that the predicted face count stays
       on target; refinement stops when it would coarsen the rest by more than 30 %. Then up to
       three rescaling passes bring the face count within 5 % of the target (the count has priority
       over the error goal). Of the results within 5 % of the target count, the one with the
       smallest error is kept (the passes are not monotone);
    4. sliver clean-up (:func:`clean_slivers`, angles below ``sliver_angle`` = 21° by default,
       a margin over the 20° quality goal).

    ``target_edge_length`` (if given) overrides ``target_faces``; ``iterations=0`` means decimation
    and clean-up only. A mesh that already has ``<= target_faces`` faces is only cleaned of
    degenerate slivers (angles below 1°, by flips/collapses) and is otherwise returned unchanged —
    never refined.
    Deterministic: no randomness is used (``rng_seed`` is only recorded, for interface stability),
    all tie-breaks are by index, so the same input gives byte-identical output. The result has the
    same boundary loop count, component count and genus as the input and is manifold and
    consistently oriented; this is verified and a ``RuntimeError`` is raised otherwise.
    Returns ``(V, F, info)`` with the method used, the final edge length and a quality report.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    sig_in = topology_signature(F, len(V))
    if not sig_in[0]:
        raise ValueError("coarsen_mesh needs a manifold input mesh")
    area = 0.5 * float(np.linalg.norm(face_normals_unnormalized(V, F), axis=1).sum())
    if target_faces is None and target_edge_length is None:
        raise ValueError("give target_faces or target_edge_length")
    if target_edge_length is not None:  # an edge length overrides a face count
        target_faces = max(4, int(round(4.0 * area / (math.sqrt(3.0) * float(target_edge_length) ** 2))))
    L = float(target_edge_length) if target_edge_length is not None else edge_length_for_face_count(area, target_faces)
    info = {"faces_in": int(len(F)), "target_faces": int(target_faces), "target_edge_length": L,
            "rng_seed": int(rng_seed)}
    if len(F) <= target_faces:
        Vc, Fc = clean_slivers(V, F, min_angle_deg=1.0, rounds=2)
        Vc, Fc, _ = _compact(Vc, Fc, np.zeros(len(Vc)))
        info.update(method="clean_only")
    else:
        Vd, Fd, method = decimate_quadric(V, F, target_faces, return_method=True)
        info["decimation"] = method
        corners = V[_boundary_corners(V, F, L, 50.0)]
        ref = _Reference(V, F)
        size = SizingField(L)
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        tol = error_tolerance * diag
        # bound on the surface change of one collapse/flip: the error goal, but never so tight that
        # the target face count cannot be reached (chord errors grow with L)
        op_tol = max(tol, 0.2 * L)
        Vc, Fc = isotropic_remesh(Vd, Fd, size, iterations=iterations, reference=ref, corners=corners,
                                  max_error=op_tol)
        # error-driven adaptation: refine the sizing field where input vertices are farther than
        # `tol` from the coarse surface, rescale it so that the predicted face count stays on the
        # target, remesh a few more iterations (a fixed, small number of passes)
        ref_c = V[F].mean(axis=1)
        ref_a = 0.5 * np.linalg.norm(face_normals_unnormalized(V, F), axis=1)

        def predicted(sz):
            return float(np.sum(ref_a * 4.0 / (math.sqrt(3.0) * sz(ref_c) ** 2)))

        passes = 0
        if iterations <= 0:
            refine_passes = 0  # no remeshing requested: decimation + clean-up only
        errs = []
        best = []  # (max error, pass, V, F) of the results whose face count is within 5 %

        def measure(Vx, Fx):
            """Error of the input vertices against the result, and of the result's boundary-edge
            midpoints against the input (a boundary chord cuts across a curved hole)."""
            _, d_, fi_ = MeshDistance(Vx, Fx).query(V)
            Tx = _Topo(Fx, len(Vx))
            B = Tx.E[Tx.bedge]
            mids = 0.5 * (Vx[B[:, 0]] + Vx[B[:, 1]])
            dm_ = ref.surf.query(mids)[1] if len(B) else np.zeros(0)
            e = max(float(d_.max()), float(dm_.max(initial=0.0)))
            errs.append(e / diag)
            if abs(len(Fx) / target_faces - 1.0) <= 0.05:
                best.append((e, len(best), Vx, Fx))
            return d_, fi_, mids, dm_

        for _ in range(refine_passes):
            d, fi, mids, dm = measure(Vc, Fc)
            hot = np.flatnonzero(d > tol)
            hot_m = np.flatnonzero(dm > tol)
            ratio = len(Fc) / target_faces
            if len(hot) == 0 and len(hot_m) == 0 and abs(ratio - 1.0) <= 0.05:
                break
            calib = len(Fc) / predicted(size)
            if len(hot) or len(hot_m):
                # worst input vertex per coarse face, and the bad boundary chords' midpoints
                o = hot[np.lexsort((hot, -d[hot], fi[hot]))]
                first = np.ones(len(o), dtype=bool)
                first[1:] = fi[o][1:] != fi[o][:-1]
                o = o[first]
                pts = np.concatenate([V[o], mids[hot_m]])
                err = np.concatenate([d[o], dm[hot_m]])
                hs = np.maximum(size(pts) * np.clip(np.sqrt(0.5 * tol / err), 0.25, 0.7), 0.3 * L)
                trial = size.refined(pts, hs)
                trial = trial.scaled(math.sqrt(calib * predicted(trial) / target_faces))
                if trial.L > 1.3 * L:
                    # the error goal is out of reach at this face count: refining further would
                    # coarsen the rest of the mesh too much; keep the current field
                    break
                size = trial
            else:
                size = size.scaled(math.sqrt(calib * predicted(size) / target_faces))
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 2), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        # the face count has priority over the error goal: rescale until within 5 % (a couple of
        # short passes at most)
        for _ in range(3 if iterations > 0 else 0):
            ratio = len(Fc) / target_faces
            if abs(ratio - 1.0) <= 0.05:
                break
            size = size.scaled(math.sqrt(ratio))
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 3), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        if passes > len(errs) - 1 or not errs:  # the last remeshed result is not measured yet
            measure(Vc, Fc)
        if best:
            # refinement passes are not monotone: keep the most accurate result on target
            best.sort(key=lambda t: (t[0], t[1]))
            Vc, Fc = best[0][2], best[0][3]
        info["refine_passes"] = passes
        info["error_per_pass"] = ",".join(f"{e:.4f}" for e in errs)
        info["remesh_edge_length"] = size.L
        info["refined_spots"] = int(len(size.points))
        Vc, Fc = clean_slivers(Vc, Fc, min_angle_deg=sliver_angle, max_length=2.0 * size.L, max_error=op_tol,
                               reference=ref)
        info.update(method="decimate+remesh")
    sig_out = topology_signature(Fc, len(Vc))
    if sig_out != sig_in:
        raise RuntimeError(f"coarsening changed the topology: {sig_in} -> {sig_out}")
    rep = mesh_report(Vc, Fc)
    info.update(faces=rep["n_faces"], vertices=rep["n_vertices"] - rep["n_unreferenced_vertices"],
                boundary_loops=rep["boundary_loops"], components=rep["components"],
                genus=sum(c["genus"] for c in rep["per_component"]), min_angle_deg=rep["angles"]["min"],
                share_30_90=rep["angles"]["share_30_90"])
    return Vc, Fc, info
