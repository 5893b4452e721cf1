"""A bounding-volume hierarchy over triangles and the exact closest-point query on it (compiled).

Build: top-down, each node's triangles split at the median of their centroids along the longest
axis of the centroids' box, down to leaves of at most ``LEAF`` triangles; every node keeps the
axis-aligned box of its triangles.  Query, per point: the best distance starts from the triangles
incident to the nearest mesh vertex (given), then a depth-first descent visits the nearer child
first and skips every box farther than the best distance found; on each leaf triangle the exact
closest point is the Voronoi-region projection of
:func:`pipeline.geometry.core.distance.closest_points_on_triangles`, with the same arithmetic.  A
triangle replaces the best only when strictly closer, so ties keep the first one found (the nearest
vertex's triangles in ascending order, then the descent's order).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.compiled import compiled

__all__ = ["LEAF", "TriangleBVH"]

#: most triangles in a leaf
LEAF = 4


@compiled
def _build(lo, hi, cen, leaf):
    """``(order, node_lo, node_hi, left, right, start, count)``: the hierarchy over the triangles with
    boxes ``lo, hi (m,3)`` and centroids ``cen (m,3)``; node 0 is the root, ``left < 0`` marks a
    leaf holding ``order[start:start+count]``."""
    m = len(cen)
    order = np.arange(m)
    cap = 2 * m + 1
    nlo = np.empty((cap, 3))
    nhi = np.empty((cap, 3))
    left = np.full(cap, -1, dtype=np.int64)
    right = np.full(cap, -1, dtype=np.int64)
    start = np.zeros(cap, dtype=np.int64)
    count = np.zeros(cap, dtype=np.int64)
    st_node = np.empty(cap, dtype=np.int64)
    st_s = np.empty(cap, dtype=np.int64)
    st_e = np.empty(cap, dtype=np.int64)
    st_node[0], st_s[0], st_e[0] = 0, 0, m
    sp, nn = 1, 1
    while sp > 0:
        sp -= 1
        node, s, e = st_node[sp], st_s[sp], st_e[sp]
        cmin = np.full(3, np.inf)
        cmax = np.full(3, -np.inf)
        for d in range(3):
            nlo[node, d] = np.inf
            nhi[node, d] = -np.inf
        for k in range(s, e):
            f = order[k]
            for d in range(3):
                nlo[node, d] = min(nlo[node, d], lo[f, d])
                nhi[node, d] = max(nhi[node, d], hi[f, d])
                cmin[d] = min(cmin[d], cen[f, d])
                cmax[d] = max(cmax[d], cen[f, d])
        start[node], count[node] = s, e - s
        axis = 0
        for d in range(1, 3):
            if cmax[d] - cmin[d] > cmax[axis] - cmin[axis]:
                axis = d
        if e - s <= leaf or cmax[axis] - cmin[axis] <= 0.0:
            continue
        sub = order[s:e].copy()
        keys = np.empty(e - s)
        for k in range(e - s):
            keys[k] = cen[sub[k], axis]
        idx = np.argsort(keys, kind="mergesort")
        for k in range(e - s):
            order[s + k] = sub[idx[k]]
        mid = (s + e) // 2
        left[node], right[node] = nn, nn + 1
        st_node[sp], st_s[sp], st_e[sp] = nn, s, mid
        st_node[sp + 1], st_s[sp + 1], st_e[sp + 1] = nn + 1, mid, e
        sp += 2
        nn += 2
    return order, nlo[:nn], nhi[:nn], left[:nn], right[:nn], start[:nn], count[:nn]


@compiled
def _closest_on_triangle(px, py, pz, V, F, f, out):
    """Closest point to ``p`` on triangle ``f`` into ``out (3,)``, bit for bit as
    ``closest_points_on_triangles`` computes it (the same operations in the same order); returns its
    distance (as ``np.linalg.norm`` sums: (x² + y²) + z²)."""
    a, b, c = F[f, 0], F[f, 1], F[f, 2]
    ax, ay, az = V[a, 0], V[a, 1], V[a, 2]
    abx, aby, abz = V[b, 0] - ax, V[b, 1] - ay, V[b, 2] - az
    acx, acy, acz = V[c, 0] - ax, V[c, 1] - ay, V[c, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    # dot products summed as numpy's einsum sums three terms: (x0 y0 + x2 y2) + x1 y1
    d1 = (abx * apx + abz * apz) + aby * apy
    d2 = (acx * apx + acz * apz) + acy * apy
    bpx, bpy, bpz = px - V[b, 0], py - V[b, 1], pz - V[b, 2]
    d3 = (abx * bpx + abz * bpz) + aby * bpy
    d4 = (acx * bpx + acz * bpz) + acy * bpy
    cpx, cpy, cpz = px - V[c, 0], py - V[c, 1], pz - V[c, 2]
    d5 = (abx * cpx + abz * cpz) + aby * cpy
    d6 = (acx * cpx + acz * cpz) + acy * cpy
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    if d1 <= 0 and d2 <= 0:
        v, w = 0.0, 0.0
    elif d3 >= 0 and d4 <= d3:
        v, w = 1.0, 0.0
    elif d6 >= 0 and d5 <= d6:
        v, w = 0.0, 1.0
    elif vc <= 0 and d1 >= 0 and d3 <= 0:
        v, w = d1 / (d1 - d3), 0.0
    elif vb <= 0 and d2 >= 0 and d6 <= 0:
        v, w = 0.0, d2 / (d2 - d6)
    elif va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v, w = 1.0 - t, t
    else:
        den = va + vb + vc
        v, w = vb / den, vc / den
    if not (math.isfinite(v) and math.isfinite(w)):      # fully degenerate: vertex A
        v, w = 0.0, 0.0
    out[0] = ax + v * abx + w * acx
    out[1] = ay + v * aby + w * acy
    out[2] = az + v * abz + w * acz
    dx, dy, dz = px - out[0], py - out[1], pz - out[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@compiled
def _box_distance2(px, py, pz, lo, hi, node):
    """Squared distance from ``p`` to the box of ``node`` (0 inside)."""
    x = max(lo[node, 0] - px, 0.0, px - hi[node, 0])
    y = max(lo[node, 1] - py, 0.0, py - hi[node, 1])
    z = max(lo[node, 2] - pz, 0.0, pz - hi[node, 2])
    return x * x + y * y + z * z


@compiled
def _query(P, V, F, order, nlo, nhi, left, right, start, count, seed_ptr, seed_faces, seed):
    """Closest points, distances and faces of the points ``P (k,3)`` (module docstring); ``seed (k,)``
    the nearest vertex of each, whose triangles ``seed_faces[seed_ptr[v]:seed_ptr[v+1]]`` go first."""
    k = len(P)
    pts = np.zeros((k, 3))
    dist = np.full(k, np.inf)
    face = np.full(k, -1, dtype=np.int64)
    q = np.empty(3)
    stack = np.empty(len(left) + 1, dtype=np.int64)
    for i in range(k):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        best = np.inf
        v = seed[i]
        for j in range(seed_ptr[v], seed_ptr[v + 1]):
            f = seed_faces[j]
            d = _closest_on_triangle(px, py, pz, V, F, f, q)
            if d < best:
                best, face[i] = d, f
                pts[i, 0], pts[i, 1], pts[i, 2] = q[0], q[1], q[2]
        stack[0] = 0
        sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if _box_distance2(px, py, pz, nlo, nhi, node) > best * best:
                continue
            if left[node] < 0:
                for j in range(start[node], start[node] + count[node]):
                    f = order[j]
                    d = _closest_on_triangle(px, py, pz, V, F, f, q)
                    if d < best:
                        best, face[i] = d, f
                        pts[i, 0], pts[i, 1], pts[i, 2] = q[0], q[1], q[2]
                continue
            a, b = left[node], right[node]
            da = _box_distance2(px, py, pz, nlo, nhi, a)
            db = _box_distance2(px, py, pz, nlo, nhi, b)
            if da > db:
                a, b, da, db = b, a, db, da
            if db <= best * best:          # the farther child below, the nearer on top
                stack[sp] = b
                sp += 1
            if da <= best * best:
                stack[sp] = a
                sp += 1
        dist[i] = best
    return pts, dist, face


class TriangleBVH:
    """The hierarchy of the triangles ``F (m,3)`` of ``V (n,3)`` (module docstring)."""

    def __init__(self, V: np.ndarray, F: np.ndarray, leaf: int = LEAF):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        T = self.V[self.F]
        (self.order, self.lo, self.hi, self.left, self.right, self.start,
         self.count) = _build(T.min(axis=1), T.max(axis=1), T.mean(axis=1), leaf)

    def closest(self, P: np.ndarray, seed: np.ndarray, seed_ptr: np.ndarray, seed_faces: np.ndarray):
        """``(points (k,3), distances (k,), face_index (k,))`` of ``P (k,3)``; ``seed (k,)`` the nearest
        vertex of each point, whose triangles ``seed_faces[seed_ptr[v]:seed_ptr[v + 1]]`` (CSR, face
        indices of ``F``) are tried first."""
        return _query(np.ascontiguousarray(P, dtype=np.float64), self.V, self.F, self.order, self.lo, self.hi,
                      self.left, self.right, self.start, self.count, np.ascontiguousarray(seed_ptr, dtype=np.int64),
                      np.ascontiguousarray(seed_faces, dtype=np.int64), np.ascontiguousarray(seed, dtype=np.int64))
