"""Exact point-to-surface distances for triangle meshes (and point-to-polyline distances).

The query is exact (every reported point is the true closest point of the surface, up to
floating point) and vectorised or compiled:

1. An upper bound of each query's distance is the distance to the nearest mesh vertex
   (``scipy.spatial.cKDTree``), tightened by the exact distance to the triangles incident to
   that vertex.
2. Triangles (``MeshDistance``): a compiled bounding-volume hierarchy
   (:mod:`pipeline.geometry.core.triangle_bvh`) is descended nearer box first, skipping every box
   farther than the best distance so far.  Segments (``SegmentDistance``): every segment lies
   inside the ball of its midpoint with radius ``r`` (half its length), so it can only be closer
   than the bound ``ub`` if ``|p - c| - r <= ub``; segments are grouped in classes of similar ``r``
   (powers of two) and one centre tree per class is queried with radius ``ub + max r`` of the class
   (a vectorised k-nearest search bounded by that radius; only queries with more than k centres in
   the ball fall back to a list-returning ball query, so the result stays exact).
3. The exact closest point on each candidate triangle is the Voronoi-region (vertex / edge / face
   region) projection of :func:`closest_points_on_triangles` (the compiled query does the same
   arithmetic in the same order, so both give the same bits), and the minimum is taken per query;
   a candidate replaces the best only when strictly closer.

``MeshDistance`` keeps its trees so that repeated queries against the same surface (projection
onto a reference surface in every remeshing iteration) do not rebuild them.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.core.topology import vertex_incidence

__all__ = [
    "closest_points_on_triangles",
    "closest_points_on_segments",
    "MeshDistance",
    "SegmentDistance",
    "closest_points_on_mesh",
    "hausdorff_distance",
]

_CHUNK = 400_000  # candidate pairs evaluated at once (bounds the transient memory)
_KNN = 24  # neighbours fetched by the vectorised k-nearest query before falling back to a ball query


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", a, b)


def closest_points_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Closest point to ``P[i]`` on triangle ``(A[i], B[i], C[i])``, all ``(k,3)``.

    The triangle is parametrised as ``A + v (B-A) + w (C-A)``; the point is classified into one of
    the seven Voronoi regions of the triangle (three vertices, three edges, interior) from the
    signs of the dot products of ``P-A``, ``P-B``, ``P-C`` with the two edge vectors, and the
    corresponding projection is returned. Degenerate triangles fall into an edge or vertex region.
    """
    P = np.asarray(P, dtype=np.float64)
    ab = B - A
    ac = C - A
    ap = P - A
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    bp = P - B
    d3 = _dot(ab, bp)
    d4 = _dot(ac, bp)
    cp = P - C
    d5 = _dot(ab, cp)
    d6 = _dot(ac, cp)

    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    # barycentric (v, w) of the closest point, region by region (first matching region wins)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v_in = vb / den
        w_in = vc / den
    conds = [
        (d1 <= 0) & (d2 <= 0),  # vertex A
        (d3 >= 0) & (d4 <= d3),  # vertex B
        (d6 >= 0) & (d5 <= d6),  # vertex C
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge AB
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge AC
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),  # edge BC
    ]
    zero = np.zeros_like(d1)
    one = np.ones_like(d1)
    v = np.select(conds, [zero, one, zero, t_ab, zero, 1.0 - t_bc], default=v_in)
    w = np.select(conds, [zero, zero, one, zero, t_ac, t_bc], default=w_in)
    bad = ~np.isfinite(v) | ~np.isfinite(w)  # fully degenerate triangle: fall back to vertex A
    if bad.any():
        v[bad] = 0.0
        w[bad] = 0.0
    return A + v[:, None] * ab + w[:, None] * ac


def closest_points_on_segments(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Closest point to ``P[i]`` on segment ``[A[i], B[i]]`` (all ``(k,3)``)."""
    d = B - A
    dd = _dot(d, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(dd > 0, _dot(P - A, d) / np.where(dd > 0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return A + t[:, None] * d


def _flatten_lists(lists) -> tuple[np.ndarray, np.ndarray]:
    lens = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    flat = np.fromiter(itertools.chain.from_iterable(lists), dtype=np.int64, count=int(lens.sum()))
    return lens, flat


class _PrimitiveSearch:
    """Bounding-ball candidate search (the segments' query, ``SegmentDistance``)."""

    def __init__(self, centers: np.ndarray, radii: np.ndarray, points: np.ndarray, point_prims: tuple):
        self.centers = centers
        self.radii = radii
        # size classes: radius within a factor two of each other
        rmax = max(float(radii.max()), 1e-300)
        cls = np.floor(np.log2(np.maximum(radii, rmax * 1e-6) / rmax)).astype(np.int64)
        self.classes = []
        for c in np.unique(cls):
            idx = np.flatnonzero(cls == c)
            self.classes.append((idx, cKDTree(centers[idx]), float(radii[idx].max())))
        self.vtree = cKDTree(points)
        # vertex -> incident primitives (CSR), used to tighten the upper bound
        self.vp_ptr, self.vp_idx = point_prims

    def _exact(self, P, qi, prims):  # pragma: no cover - overridden
        raise NotImplementedError

    def query(self, P: np.ndarray):
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        k = len(P)
        if k == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
        _, nv = self.vtree.query(P)
        # tighten with the primitives incident to the nearest vertex
        cnt = self.vp_ptr[nv + 1] - self.vp_ptr[nv]
        qi = np.repeat(np.arange(k), cnt)
        start = np.repeat(self.vp_ptr[nv], cnt)
        off = np.arange(len(qi)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        prims = self.vp_idx[start + off]
        best_d, best_p, best_f = self._reduce(P, qi, prims, k)
        ub = best_d * (1 + 1e-9) + 1e-300
        for idx, tree, rcls in self.classes:
            q, flat = self._ball(tree, P, ub + rcls)
            if len(flat) == 0:
                continue
            f = idx[flat]
            keep = np.linalg.norm(P[q] - self.centers[f], axis=1) - self.radii[f] <= ub[q]
            q, f = q[keep], f[keep]
            if len(q) == 0:
                continue
            d, p, ff = self._reduce(P, q, f, k)
            better = d < best_d
            best_d[better] = d[better]
            best_p[better] = p[better]
            best_f[better] = ff[better]
        return best_p, best_d, best_f

    @staticmethod
    def _ball(tree, P, radius, kmax=_KNN):
        """All (query, point) pairs within ``radius`` (per query): a fixed-size k-nearest query
        (vectorised) and, only for the queries whose k-th neighbour is still inside the radius,
        an exact ball query."""
        k = len(P)
        kk = min(kmax, tree.n)
        dd, ii = tree.query(P, k=kk, distance_upper_bound=float(radius.max()) * (1 + 1e-12))
        dd = dd.reshape(k, kk)
        ii = ii.reshape(k, kk)
        inside = dd <= radius[:, None]
        full = inside[:, -1]
        valid = inside & ~full[:, None]
        q = np.nonzero(valid)[0]
        flat = ii[valid]
        over = np.flatnonzero(full)
        if len(over):
            lists = tree.query_ball_point(P[over], radius[over], return_sorted=False)
            lens, fl = _flatten_lists(lists)
            q = np.concatenate([q, np.repeat(over, lens)])
            flat = np.concatenate([flat, fl])
        return q, flat.astype(np.int64)

    def _reduce(self, P, qi, prims, k):
        """Minimum exact distance per query over the (query, primitive) pairs."""
        best_d = np.full(k, np.inf)
        best_p = np.zeros((k, 3))
        best_f = np.full(k, -1, dtype=np.int64)
        for s in range(0, len(qi), _CHUNK):
            q = qi[s : s + _CHUNK]
            f = prims[s : s + _CHUNK]
            cp = self._exact(P[q], f)
            d = np.linalg.norm(P[q] - cp, axis=1)
            # group the pairs by query (they mostly arrive grouped already), take the minimum per
            # group with reduceat and keep the first pair attaining it (deterministic tie-break)
            if len(q) > 1 and np.any(q[1:] < q[:-1]):
                o = np.argsort(q, kind="stable")
                q, f, cp, d = q[o], f[o], cp[o], d[o]
            start = np.flatnonzero(np.concatenate([[True], q[1:] != q[:-1]]))
            gmin = np.minimum.reduceat(d, start)
            cnt = np.diff(np.concatenate([start, [len(q)]]))
            is_min = d == np.repeat(gmin, cnt)
            mins = np.flatnonzero(is_min)
            firstm = np.ones(len(mins), dtype=bool)
            firstm[1:] = q[mins[1:]] != q[mins[:-1]]
            sel = mins[firstm]
            qq = q[sel]
            better = d[sel] < best_d[qq]
            qq = qq[better]
            sel = sel[better]
            best_d[qq] = d[sel]
            best_p[qq] = cp[sel]
            best_f[qq] = f[sel]
        return best_d, best_p, best_f


class MeshDistance:
    """Reusable exact closest-point queries against a fixed triangle mesh ``(V, F)``: the nearest
    referenced vertex of each query point (``cKDTree``) seeds the search with its incident triangles,
    then a compiled bounding-volume hierarchy finds the closest triangle
    (:class:`~pipeline.geometry.core.triangle_bvh.TriangleBVH`)."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        from pipeline.geometry.core.triangle_bvh import TriangleBVH

        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        if len(self.F) == 0:
            raise ValueError("MeshDistance needs at least one face")
        used = np.unique(self.F)
        # only referenced vertices seed the upper bound (an unreferenced vertex is not on the surface)
        self.vp_ptr, self.vp_idx = vertex_incidence(np.searchsorted(used, self.F), len(used))
        self.vtree = cKDTree(self.V[used])
        self.bvh = TriangleBVH(self.V, self.F)

    def query(self, P: np.ndarray):
        """Return ``(points (k,3), distances (k,), face_index (k,))`` of the closest surface points."""
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        if len(P) == 0:
            return np.zeros((0, 3)), np.zeros(0), np.zeros(0, dtype=np.int64)
        _, nv = self.vtree.query(P)
        return self.bvh.closest(P, nv, self.vp_ptr, self.vp_idx)


class SegmentDistance(_PrimitiveSearch):
    """Reusable exact closest-point queries against a set of segments ``V[E]`` (e.g. a boundary)."""

    def __init__(self, V: np.ndarray, E: np.ndarray):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.E = np.ascontiguousarray(E, dtype=np.int64).reshape(-1, 2)
        if len(self.E) == 0:
            raise ValueError("SegmentDistance needs at least one segment")
        c = 0.5 * (self.V[self.E[:, 0]] + self.V[self.E[:, 1]])
        r = 0.5 * np.linalg.norm(self.V[self.E[:, 0]] - self.V[self.E[:, 1]], axis=1)
        used = np.unique(self.E)
        ptr, idx = vertex_incidence(np.searchsorted(used, self.E), len(used))
        super().__init__(c, r, self.V[used], (ptr, idx))

    def _exact(self, P, e):
        S = self.E[e]
        return closest_points_on_segments(P, self.V[S[:, 0]], self.V[S[:, 1]])


def closest_points_on_mesh(V: np.ndarray, F: np.ndarray, P: np.ndarray):
    """Exact closest points of the surface ``(V, F)`` to the query points ``P (k,3)``.

    Returns ``(points (k,3), distances (k,), face_index (k,))``. Ties between faces (a closest
    point on a shared edge or vertex) are resolved deterministically (first candidate found).
    """
    return MeshDistance(V, F).query(P)


def _samples(V: np.ndarray, F: np.ndarray, dense: bool) -> np.ndarray:
    """Referenced vertices; with ``dense`` also edge midpoints and face centroids."""
    pts = [V[np.unique(F)]]
    if dense and len(F):
        E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
        pts += [0.5 * (V[E[:, 0]] + V[E[:, 1]]), V[F].mean(axis=1)]
    return np.concatenate(pts)


def hausdorff_distance(VA: np.ndarray, FA: np.ndarray, VB: np.ndarray, FB: np.ndarray, dense: bool = False) -> float:
    """Symmetric Hausdorff distance between two triangle meshes, sampled at the vertices.

    ``max( max_{a in S(A)} d(a, surface B), max_{b in S(B)} d(b, surface A) )`` with ``S`` the
    referenced vertices (``dense=True``: also every edge midpoint and face centroid). The
    point-to-surface part is exact, the outer maximum is taken over the samples only, so this is
    a lower bound of the true Hausdorff distance that is tight when both meshes are fine relative
    to their distance.
    """
    VA = np.asarray(VA, dtype=np.float64)
    VB = np.asarray(VB, dtype=np.float64)
    FA = np.asarray(FA, dtype=np.int64)
    FB = np.asarray(FB, dtype=np.int64)
    dab = MeshDistance(VB, FB).query(_samples(VA, FA, dense))[1]
    dba = MeshDistance(VA, FA).query(_samples(VB, FB, dense))[1]
    return float(max(dab.max(initial=0.0), dba.max(initial=0.0)))
