"""Exact point-to-surface distances for triangle meshes (and point-to-polyline distances).

The query is exact (every reported point is the true closest point of the surface, up to
floating point) and vectorised:

1. An upper bound ``ub`` of each query's distance is the distance to the nearest mesh vertex
   (``scipy.spatial.cKDTree``), tightened by the exact distance to the triangles incident to
   that vertex.
2. Every triangle ``f`` lies inside the ball of its centroid ``c_f`` with radius ``r_f`` (largest
   centroid-to-corner distance), so it can only be closer than ``ub`` if
   ``|p - c_f| - r_f <= ub``. Triangles are grouped in classes of similar ``r_f`` (powers of two)
   and one centroid tree per class is queried with radius ``ub + max r_f`` of the class, which
   keeps the candidate lists short on meshes with very uneven triangle sizes.
3. The exact closest point on each remaining candidate triangle is computed with a vectorised
   Voronoi-region (vertex / edge / face region) classification and the minimum is taken per query.

``MeshDistance`` keeps the trees so that repeated queries against the same surface (projection
onto a reference surface in every remeshing iteration) do not rebuild them.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "closest_points_on_triangles",
    "closest_points_on_segments",
    "MeshDistance",
    "SegmentDistance",
    "closest_points_on_mesh",
    "hausdorff_distance",
]

_CHUNK = 400_000  # candidate pairs evaluated at once (bounds the transient memory)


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

    out = np.empty_like(P)
    done = np.zeros(len(P), dtype=bool)

    def assign(mask, pts):
        m = mask & ~done
        out[m] = pts[m] if pts.ndim == 2 else pts
        done[m] = True

    # vertex regions
    assign((d1 <= 0) & (d2 <= 0), A)
    assign((d3 >= 0) & (d4 <= d3), B)
    assign((d6 >= 0) & (d5 <= d6), C)
    with np.errstate(divide="ignore", invalid="ignore"):
        # edge AB
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        t = np.where(m, d1 / np.where(m, d1 - d3, 1.0), 0.0)
        assign(m, A + t[:, None] * ab)
        # edge AC
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        t = np.where(m, d2 / np.where(m, d2 - d6, 1.0), 0.0)
        assign(m, A + t[:, None] * ac)
        # edge BC
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        den = (d4 - d3) + (d5 - d6)
        t = np.where(m, (d4 - d3) / np.where(m, den, 1.0), 0.0)
        assign(m, B + t[:, None] * (C - B))
        # interior
        den = va + vb + vc
        ok = np.abs(den) > 0
        v = np.where(ok, vb / np.where(ok, den, 1.0), 0.0)
        w = np.where(ok, vc / np.where(ok, den, 1.0), 0.0)
    assign(~done, A + v[:, None] * ab + w[:, None] * ac)
    return out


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
    """Bounding-ball candidate search shared by triangles and segments."""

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
            lists = tree.query_ball_point(P, ub + rcls, return_sorted=False)
            lens, flat = _flatten_lists(lists)
            if len(flat) == 0:
                continue
            q = np.repeat(np.arange(k), lens)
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
            # lexicographic (query, distance, primitive) order -> first per query is the best;
            # ties broken by the primitive index for determinism
            order = np.lexsort((f, d, q))
            q_s = q[order]
            first = np.ones(len(q_s), dtype=bool)
            first[1:] = q_s[1:] != q_s[:-1]
            sel = order[first]
            qq = q[sel]
            better = (d[sel] < best_d[qq]) | ((d[sel] == best_d[qq]) & (f[sel] < best_f[qq]))
            qq = qq[better]
            sel = sel[better]
            best_d[qq] = d[sel]
            best_p[qq] = cp[sel]
            best_f[qq] = f[sel]
        return best_d, best_p, best_f


def _csr_incidence(idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex -> primitive incidence (CSR) of an index array ``idx`` (p, d)."""
    flat = idx.ravel()
    prim = np.repeat(np.arange(len(idx)), idx.shape[1])
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=ptr[1:])
    return ptr, prim[order]


class MeshDistance(_PrimitiveSearch):
    """Reusable exact closest-point queries against a fixed triangle mesh ``(V, F)``."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        if len(self.F) == 0:
            raise ValueError("MeshDistance needs at least one face")
        T = self.V[self.F]
        c = T.mean(axis=1)
        r = np.linalg.norm(T - c[:, None, :], axis=2).max(axis=1)
        used = np.unique(self.F)
        # only referenced vertices seed the upper bound (an unreferenced vertex is not on the surface)
        ptr, idx = _csr_incidence(np.searchsorted(used, self.F), len(used))
        super().__init__(c, r, self.V[used], (ptr, idx))

    def _exact(self, P, f):
        T = self.F[f]
        return closest_points_on_triangles(P, self.V[T[:, 0]], self.V[T[:, 1]], self.V[T[:, 2]])

    def query(self, P: np.ndarray):
        """Return ``(points (k,3), distances (k,), face_index (k,))`` of the closest surface points."""
        return super().query(P)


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
        ptr, idx = _csr_incidence(np.searchsorted(used, self.E), len(used))
        super().__init__(c, r, self.V[used], (ptr, idx))

    def _exact(self, P, e):
        S = self.E[e]
        return closest_points_on_segments(P, self.V[S[:, 0]], self.V[S[:, 1]])


def closest_points_on_mesh(V: np.ndarray, F: np.ndarray, P: np.ndarray):
    """Exact closest points of the surface ``(V, F)`` to the query points ``P (k,3)``.

    Returns ``(points (k,3), distances (k,), face_index (k,))``. Ties between faces (a closest
    point on a shared edge or vertex) are resolved towards the smallest face index.
    """
    return MeshDistance(V, F).query(P)


def hausdorff_distance(VA: np.ndarray, FA: np.ndarray, VB: np.ndarray, FB: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two triangle meshes, sampled at the vertices.

    ``max( max_{a in vertices(A)} d(a, surface B), max_{b in vertices(B)} d(b, surface A) )``:
    the point-to-surface part is exact, the outer maximum is taken over the vertices only (not
    over edge or face interiors), so this is a lower bound of the true Hausdorff distance that is
    tight when both meshes are fine relative to their distance.
    """
    FA = np.asarray(FA, dtype=np.int64)
    FB = np.asarray(FB, dtype=np.int64)
    ua = np.unique(FA)
    ub = np.unique(FB)
    dab = MeshDistance(VB, FB).query(np.asarray(VA)[ua])[1]
    dba = MeshDistance(VA, FA).query(np.asarray(VB)[ub])[1]
    return float(max(dab.max(initial=0.0), dba.max(initial=0.0)))
