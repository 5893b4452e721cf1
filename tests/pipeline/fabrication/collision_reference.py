"""The numpy versions that compiled loops replaced, kept as independent references for the tests: the
slab distance (vectorised over pairs; :mod:`pipeline.fabrication.slab_kernel`) and the candidate search
of a k-d tree of centroids per size class against samples of the segments
(:mod:`pipeline.fabrication.ball_grid`)."""

import numpy as np
from scipy.spatial import cKDTree


def slab_polygons(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, T: np.ndarray):
    """Each triangle ``T[i] (3,3)`` clipped to the slab ``0 <= (x − tip[i])·axis[i] <= length[i]`` and
    projected across the axis: ``(Q (k,9,3), count (k,))``, the polygon's corners as offsets from the
    axis line (perpendicular to it) in boundary order, the first ``count`` slots valid (0: the triangle
    misses the slab).  Per edge: its first corner if inside the slab, then its crossings of the two
    end planes in order along the edge."""
    rel = T - tip[:, None, :]
    h = np.einsum("ikj,ij->ik", rel, axis)                                  # heights (k,3)
    q = rel - h[:, :, None] * axis[:, None, :]                              # offsets from the line
    L = length[:, None]
    hi, hj = h, np.roll(h, -1, axis=1)
    qi, qj = q, np.roll(q, -1, axis=1)
    dh = hj - hi
    with np.errstate(divide="ignore", invalid="ignore"):
        s0 = np.where(dh != 0, (0.0 - hi) / dh, np.nan)
        s1 = np.where(dh != 0, (L - hi) / dh, np.nan)
    s_lo, s_hi = np.fmin(s0, s1), np.fmax(s0, s1)
    ok_lo, ok_hi = (s_lo > 0) & (s_lo < 1), (s_hi > 0) & (s_hi < 1)
    s_lo, s_hi = np.where(ok_lo, s_lo, 0.0), np.where(ok_hi, s_hi, 0.0)
    corner_in = (hi >= 0) & (hi <= L)
    pts = np.stack([qi, qi + s_lo[..., None] * (qj - qi), qi + s_hi[..., None] * (qj - qi)], axis=2)  # (k,3,3,3)
    valid = np.stack([corner_in, ok_lo, ok_hi], axis=2).reshape(len(T), 9)
    pts = pts.reshape(len(T), 9, 3)
    order = np.argsort(~valid, axis=1, kind="stable")                       # valid slots first, in order
    return np.take_along_axis(pts, order[:, :, None], axis=1), valid.sum(axis=1)


def axis_distance_in_slab_numpy(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Smallest distance from the axis line ``tip[i] + t axis[i]`` to the points of triangle ``T[i]``
    with ``0 <= t <= length[i]`` (``inf`` when the triangle misses the slab): zero when the projected
    clipped polygon (:func:`slab_polygons`) contains the axis, else its nearest edge."""
    Q, n = slab_polygons(tip, axis, length, T)
    m = np.arange(9)[None, :]
    nxt = np.where(m + 1 < n[:, None], m + 1, 0)
    A, B = Q, np.take_along_axis(Q, nxt[:, :, None], axis=1)
    d = B - A
    dd = np.einsum("ikj,ikj->ik", d, d)
    t = np.clip(-np.einsum("ikj,ikj->ik", A, d) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    dist = np.linalg.norm(A + t[:, :, None] * d, axis=2)
    edge = m < n[:, None]
    dmin = np.where(edge, dist, np.inf).min(axis=1)
    # origin inside the convex projected polygon: every edge turns the same way around it
    turn = np.einsum("ikj,ij->ik", np.cross(A, B), axis)
    scale = np.einsum("ikj,ikj->ik", A, A).max(axis=1) + 1e-300
    pos = np.where(edge, turn >= -1e-12 * scale[:, None], True).all(axis=1)
    neg = np.where(edge, turn <= 1e-12 * scale[:, None], True).all(axis=1)
    area = np.abs(np.where(edge, turn, 0.0).sum(axis=1))
    inside = (n >= 3) & (pos | neg) & (area > 1e-9 * scale)
    return np.where(inside, 0.0, dmin)


def segment_point_distance(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distance from ``P[i]`` to the segment ``[A[i], B[i]]`` (all ``(k, 3)``); a zero-length segment is
    its point."""
    d = B - A
    dd = np.einsum("ij,ij->i", d, d)
    t = np.einsum("ij,ij->i", P - A, d) / np.where(dd > 0, dd, 1.0)
    t = np.clip(np.where(dd > 0, t, 0.0), 0.0, 1.0)
    return np.linalg.norm(P - A - t[:, None] * d, axis=1)


def near_segments_kdtree(spheres, P0: np.ndarray, P1: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """``TriangleSpheres.near_segments`` by sampling each segment at the reach and querying a k-d tree
    of centroids per size class (``spheres.classes``), the duplicates removed by ``np.unique``."""
    P0, P1 = np.asarray(P0, float), np.asarray(P1, float)
    if not len(P0) or not len(spheres.T):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    h = max(float(reach), 1e-12)
    L = np.linalg.norm(P1 - P0, axis=1)
    n = np.ceil(L / h).astype(np.int64) + 1                 # samples per segment, spacing <= h
    seg = np.repeat(np.arange(len(P0)), n)
    first = np.repeat(np.cumsum(n) - n, n)
    s = (np.arange(len(seg)) - first) / np.maximum(n[seg] - 1, 1)
    S = P0[seg] + s[:, None] * (P1 - P0)[seg]
    stree = cKDTree(S)
    pairs = []
    for idx in spheres.classes:
        m = stree.sparse_distance_matrix(cKDTree(spheres.centers[idx]), reach + float(spheres.radii[idx].max()) + 0.5 * h,
                                         output_type="ndarray")
        if len(m):
            pairs.append(seg[m["i"]] * len(spheres.T) + idx[m["j"]])
    if not pairs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    key = np.unique(np.concatenate(pairs))
    si, fi = key // len(spheres.T), key % len(spheres.T)
    keep = segment_point_distance(spheres.centers[fi], P0[si], P1[si]) - spheres.radii[fi] <= reach
    return si[keep], fi[keep]
