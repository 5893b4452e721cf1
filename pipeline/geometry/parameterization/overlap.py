"""Distortion and overlap of flattened pieces: signed plane areas, the singular values of each
triangle's affine map, the length mismatch of glued edge pairs, winding numbers and the overlap test
of a piece, and point location in the plane.

Overlap (:func:`piece_overlap`): flipped triangles (signed UV area ≤ 0) and global self-overlap of
the outline: the outline is noded with shapely, the faces of the arrangement get their winding
number, and the area covered twice or more is ``Σ area · max(w − 1, 0)``.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.parameterization.pieces import PieceLayout

__all__ = ["signed_uv_areas", "triangle_stretch", "face_stretch", "glue_mismatch", "winding_numbers", "piece_overlap",
           "faces_containing"]


def signed_uv_areas(uv, F) -> np.ndarray:
    """Signed area of each triangle in the plane (positive = counter-clockwise)."""
    p0, p1, p2 = uv[F[:, 0]], uv[F[:, 1]], uv[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def triangle_stretch(V, F, uv) -> tuple[np.ndarray, np.ndarray]:
    """Singular values ``(σ1, σ2)``, σ1 ≥ σ2, of the linear map ``J = Q P⁻¹`` from each 3-D triangle
    (edge matrix ``P`` in a local orthonormal frame, upper triangular: ``p00 = |e1|``,
    ``p01 = e1·e2 / |e1|``, ``p11 = |e1 × e2| / |e1|``) to its UV image (edge matrix ``Q``), in closed
    form: ``σ1² = (‖J‖²_F + √(‖J‖⁴_F − 4 det(J)²)) / 2`` and ``σ2 = |det J| / σ1`` (no cancellation for
    thin images, nor for needles in 3-D)."""
    x0, x1, x2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = x1 - x0, x2 - x0
    p00 = np.linalg.norm(e1, axis=1)                               # P = [[p00, p01], [0, p11]]
    p01 = np.einsum("ij,ij->i", e2, e1) / p00
    # the height |e1 × e2| / |e1|: sqrt(|e2|² − p01²) cancels to 0 on a needle (an angle below ~1e-8 rad)
    p11 = np.linalg.norm(np.cross(e1, e2), axis=1) / p00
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


def face_stretch(V, F, uv) -> np.ndarray:
    """Isometric stretch max(σ₁, 1/σ₂) of every triangle (σ the singular values of its affine map)."""
    s1, s2 = triangle_stretch(V, F, uv)
    return np.maximum(s1, 1.0 / np.maximum(s2, 1e-300))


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


def winding_numbers(points: np.ndarray, ring: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Winding number of the closed polyline ``ring`` (k,2) around each point (q,2): signed crossings
    of the rightward ray from the point, +1 for an edge going up with the point on its left, −1 for
    one going down with the point on its right (no trigonometry; points in chunks to bound memory).
    Returns ``(q,) int64``."""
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
    w = winding_numbers(reps, ring)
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
