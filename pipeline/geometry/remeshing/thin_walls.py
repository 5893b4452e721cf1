"""Thin walls before coarsening: a hollow shell (a 3D-print model's wall) or a thin plate whose two
sides lie closer together than the coarse edges are long, and the one side to keep.

A coarse mesh with edges of length h cannot keep two sheets a fraction of h apart: the remesher's
projection puts neighbouring vertices on either sheet, so faces zig-zag between them (a hollow bust
with walls 0.1 h thick came out with 29 % of its coarse faces facing inwards), and the flow folds the
rest. Such an input is detected by probing through the wall (:func:`wall_probe`), its faces are
split into the two sides of the wall (:func:`wall_sides`, a balanced cut of a signed face graph) and
the outer side is kept (:func:`outer_side`, :func:`keep_outer_wall`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import eigsh
from scipy.spatial import cKDTree

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import face_areas, face_normals
from pipeline.geometry.core.topology import (face_adjacency, face_components, graph_components,
                                            split_nonmanifold_vertices)
from pipeline.geometry.remeshing.edits import drop_unreferenced

__all__ = ["wall_probe", "thin_wall_share", "wall_sides", "outer_side", "keep_outer_wall"]

# probes of the quick test whether a mesh has thin walls at all (every k-th face)
PROBE_SAMPLES = 2000
# above this many faces :func:`thin_wall_share` finds its probes' closest points among face centroids
LOCAL_ABOVE = 200_000
# a mesh is a thin-walled one when more than this share of its area has a wall thinner than the depth
THIN_SHARE = 0.5
# rounds of :func:`without_islands` at most (each gives one side's islands to the other side)
ISLAND_ROUNDS = 32


def wall_probe(V: np.ndarray, F: np.ndarray, depth: float,
               faces: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Probe through the wall under each face ``f`` of ``faces`` (default: all): the point
    ``q = c_f − depth · n_f`` (centroid c, unit normal n) lies inside the material if the wall is at
    least ``depth`` thick. If its closest surface point p (on face g) is nearer than ``depth`` and
    q lies on the outer side of g, ``(q − p) · n_g > 0``, the probe has passed through the wall.

    Returns ``(thin (k,) bool, across (k,) int)``: whether the wall under each probed face is
    thinner than ``depth``, and the face g found across it."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    faces = np.arange(len(F)) if faces is None else np.asarray(faces, dtype=np.int64)
    N = face_normals(V, F)
    q = V[F[faces]].mean(axis=1) - depth * N[faces]
    p, d, g = MeshDistance(V, F).query(q)
    through = np.einsum("ij,ij->i", q - p, N[g]) > 0.0
    return through & (d < depth), g


def thin_wall_share(V: np.ndarray, F: np.ndarray, depth: float, samples: int = PROBE_SAMPLES) -> float:
    """The area share of ``(V, F)`` whose wall is thinner than ``depth`` (:func:`wall_probe`), from
    every k-th face (``samples`` probes at most; deterministic). On a mesh of more than LOCAL_ABOVE
    faces (a scan of millions, where building the exact closest-point search takes seconds) the
    closest point of a probe is taken to be the nearest face centroid, whose faces are then far
    smaller than ``depth``."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    faces = np.arange(0, len(F), max(len(F) // samples, 1))
    if len(F) <= LOCAL_ABOVE:
        thin, _ = wall_probe(V, F, depth, faces)
    else:
        C = (V[F[:, 0]] + V[F[:, 1]] + V[F[:, 2]]) / 3.0
        N = face_normals(V, F[faces])
        q = C[faces] - depth * N
        d, g = cKDTree(C).query(q)
        thin = (d < depth) & (np.einsum("ij,ij->i", q - C[g], face_normals(V, F[g])) > 0.0)
    A = face_areas(V, F[faces])
    return float(A[thin].sum() / max(A.sum(), 1e-300))


def wall_sides(V: np.ndarray, F: np.ndarray, thin: np.ndarray, across: np.ndarray) -> np.ndarray:
    """Split the faces into the two sides of a thin wall: ``side (m,) bool``, constant on each side.

    A signed graph on the faces: faces sharing an edge should agree (+1), a thin face and the face
    across its wall (``thin``, ``across`` from :func:`wall_probe` on all faces) should differ (−1).
    The labelling x ∈ {±1} with the fewest violations is relaxed to the eigenvector of the smallest
    eigenvalue of the signed Laplacian

        x·Lx = Σ_(f,g) adjacent (x_f − x_g)² + Σ_(f,g) across (x_f + x_g)²,

    found by shift-invert Lanczos (``scipy.sparse.linalg.eigsh``, a fixed start vector; a symmetric
    start such as ``(c_f − c̄) · n_f`` misses the mode of a plate, whose two sides both face
    outwards), and x > 0 is one side (which one is :func:`outer_side`'s question). Islands (a side's connected regions other than its largest) are then given to
    the other side (:func:`without_islands`) until each side is one region. Where nothing is thin (a
    thick stretch of the wall) the labels follow the neighbours. The faces must form one group
    joined by shared edges or across the wall (another group would be another exact null vector)."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    m = len(F)
    adj = face_adjacency(F)
    f = np.repeat(np.arange(m), 3)
    g = adj.ravel()
    inner = g > f
    i = np.flatnonzero(thin)
    j = np.asarray(across)[i]
    i, j = i[i != j], j[i != j]
    same = sp.coo_matrix((np.ones(inner.sum()), (f[inner], g[inner])), shape=(m, m))
    differ = sp.coo_matrix((np.ones(len(i)), (i, j)), shape=(m, m))
    same, differ = (same + same.T).tocsr(), (differ + differ.T).tocsr()
    degree = np.asarray(same.sum(axis=1)).ravel() + np.asarray(differ.sum(axis=1)).ravel()
    L = sp.diags(degree) - same + differ
    start = np.random.default_rng(0).standard_normal(m)   # fixed: ARPACK is then deterministic
    _, x = eigsh(L.tocsc(), k=1, sigma=-1e-6 * float(degree.mean()), which="LM", v0=start)
    return without_islands(adj, x[:, 0] > 0, face_areas(V, F))


def without_islands(adjacency: np.ndarray, side: np.ndarray, A: np.ndarray) -> np.ndarray:
    """``side (m,) bool`` with every connected region of either side except that side's largest (by
    area ``A``) given to the other side. The rounds alternate between the sides: the islands of one
    side never touch each other, so each joins the regions of the other side around it (flipping
    two touching islands of both sides at once would only swap them). Stops when each side is one
    region, or after ISLAND_ROUNDS rounds."""
    side = side.copy()
    quiet = 0
    for r in range(ISLAND_ROUNDS):
        s = side if r % 2 == 0 else ~side
        count, label = face_components(adjacency, s)
        if count > 1:
            area = np.bincount(label[s], A[s])
            island = np.bincount(label[s], minlength=len(area)) > 0
            island[np.argmax(area)] = False
            flip = s & island[np.maximum(label, 0)]
            side[flip] = ~side[flip]
            quiet = 0
        else:
            quiet += 1
            if quiet == 2:
                break
    return side


def outer_side(V: np.ndarray, F: np.ndarray, side: np.ndarray) -> bool:
    """Which side of :func:`wall_sides` is the outer one: the side whose faces enclose the larger
    signed volume ``Σ_f A_f n_f · (c_f − c̄) / 3`` (the divergence theorem; an outer wall encloses
    the shell, an inner wall's normals point into its cavity, a negative volume)."""
    A, N = face_areas(V, F), face_normals(V, F)
    C = V[F].mean(axis=1)
    w = A * np.einsum("ij,ij->i", N, C - (A @ C) / A.sum())
    return bool(w[side].sum() >= w[~side].sum())


def keep_outer_wall(V: np.ndarray, F: np.ndarray, depth: float):
    """The outer side of a thin-walled mesh ``(V, F)``: walls probed at ``depth`` on every face
    (:func:`wall_probe`). The faces joined by shared edges or across a thin wall form groups (a
    closed hollow ball is two parts but one group); in each group whose thin share of the area
    exceeds THIN_SHARE the sides are split (:func:`wall_sides`) and the outer one kept
    (:func:`outer_side`); other groups are kept whole. Vertices where kept faces meet at one point
    only are then split (:func:`split_nonmanifold_vertices`). Returns ``(V', F', dropped area
    share)``."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    m = len(F)
    thin, across = wall_probe(V, F, depth)
    A = face_areas(V, F)
    adj = face_adjacency(F).ravel()
    f = np.repeat(np.arange(m), 3)
    links = np.concatenate([np.stack([f[adj >= 0], adj[adj >= 0]], axis=1),
                            np.stack([np.flatnonzero(thin), across[thin]], axis=1)])
    count, group = graph_components(m, links)
    keep = np.ones(m, dtype=bool)
    for k in range(count):   # one step per group (a handful of parts), each a sparse solve
        faces = np.flatnonzero(group == k)
        if A[faces][thin[faces]].sum() <= THIN_SHARE * A[faces].sum():
            continue
        Vp, Fp, _ = drop_unreferenced(V, F[faces])
        local = np.full(m, -1, dtype=np.int64)
        local[faces] = np.arange(len(faces))
        side = wall_sides(Vp, Fp, thin[faces], np.where(thin[faces], local[across[faces]], 0))
        keep[faces] = side if outer_side(Vp, Fp, side) else ~side
    Vk, Fk, _ = drop_unreferenced(V, F[keep])
    Fk, source = split_nonmanifold_vertices(Fk, len(Vk))
    return Vk[source], Fk, float(A[~keep].sum() / A.sum())
