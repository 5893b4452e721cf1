"""Small handles before coarsening: tunnels a coarse mesh cannot hold without folding.

A scan's surface can carry handles far smaller than the coarse edge h: a tunnel through a thin flap,
two sheets fused at a point. The coarse mesh must keep the genus (the remesher verifies it), so each
such handle is squeezed into the dozen faces a torus needs at least (seven vertices, fourteen faces),
and at edge length h those faces can only fold over each other: the flow cannot unfold them (its
orientation guard keeps every face the way the coarse mesh turned it), and they come out of develop
as inverted faces and folded edges. :func:`close_small_handles` finds every handle that fits inside a
geodesic ball of a given radius and replaces the smallest patch holding it (a disk with handles) by
a fan around the mean of its rim, as :func:`~.scan_repair.fill_loops` closes a pinhole.

* seeds: one vertex per cubic cell of side ``radius / 2`` (:func:`ball_seeds`);
* balls: the faces whose three vertices lie within ``radius`` of a seed along the edges
  (:func:`geodesic_balls`, :func:`ball_faces`); a ball holding a handle has Euler characteristic
  χ = 2 − 2g − b ≤ −1, so only balls with χ ≤ 0 (:func:`ball_euler_characteristics`; one loose
  disk at the rim may raise it by one) are looked at closely;
* patch: the smallest of four radii at which the seed's face-connected part of the ball is a disk
  with handles (one boundary loop, genus ≥ 1; :func:`handle_patch`);
* repair: vertex-disjoint patches, smallest first, are cut out and their holes filled
  (:func:`replace_by_disks`); the result must be manifold, consistently oriented and keep the
  boundary loops and components, with the genus lowered by the patches' genera, or each patch is
  tried alone.

Python loops run over chunks of seeds, over the few balls that pass the χ test and over the patches
kept, never over vertices or faces.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from pipeline.geometry.core.topology import (boundary_loops, face_adjacency, face_components,
                                             split_nonmanifold_vertices, topology_signature, unique_edges,
                                             vertex_incidence)
from pipeline.geometry.remeshing.edits import drop_unreferenced
from pipeline.geometry.remeshing.scan_repair import fill_loops

__all__ = ["ball_seeds", "geodesic_balls", "ball_faces", "ball_euler_characteristics", "handle_patch",
           "replace_by_disks", "closes_locally", "close_small_handles"]

# seeds whose balls are searched at once (the distances of a chunk are a dense (chunk, n) array)
SEED_CHUNK = 128
# the fractions of the radius at which a ball that may hold a handle is tried, smallest first
PATCH_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def ball_seeds(V: np.ndarray, F: np.ndarray, spacing: float) -> np.ndarray:
    """``(k,) int64``: the lowest-index vertex used by ``F`` in every cubic cell of side ``spacing``
    (a grid from the smallest coordinates), ascending; every point of the surface lies within
    ``√3 · spacing`` of one."""
    used = np.flatnonzero(np.bincount(F.ravel(), minlength=len(V)))
    cell = np.floor((V[used] - V[used].min(axis=0)) / spacing).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return np.sort(used[first])


def geodesic_balls(V: np.ndarray, F: np.ndarray, seeds: np.ndarray, radius: float):
    """The vertices within ``radius`` of each seed along the edges of ``(V, F)`` (Dijkstra, stopped
    at the radius, ``SEED_CHUNK`` seeds at a time). Returns ``(ball (p,), vertex (p,), distance (p,))``:
    one row per (seed position in ``seeds``, vertex) pair, ordered by ball, then vertex.

    An edge path is never shorter than the straight distance, so every path within the radius stays
    among the vertices within ``radius`` of its seed in space: each chunk (seeds in spatial order, so a
    chunk is a compact set of cells) runs on the subgraph of those vertices only. The distances are
    the whole graph's, bit for bit (each vertex's distance is relaxed from the same settled
    neighbours)."""
    from scipy.spatial import cKDTree

    E, _ = unique_edges(F)
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V))).tocsr()
    used = np.flatnonzero(np.bincount(F.ravel(), minlength=len(V)))
    tree = cKDTree(V[used])
    order = np.lexsort(np.floor((V[seeds] - V[used].min(axis=0)) / radius).T[::-1])
    out = ([], [], [])
    for start in range(0, len(seeds), SEED_CHUNK):
        chunk = order[start:start + SEED_CHUNK]
        near = np.unique(np.concatenate(tree.query_ball_point(V[seeds[chunk]], radius * (1 + 1e-9))))
        sub = used[near]
        local = np.searchsorted(sub, seeds[chunk])
        D = csgraph.dijkstra(G[sub][:, sub], directed=False, indices=local, limit=radius)
        b, v = np.nonzero(np.isfinite(D))
        for part, x in zip(out, (chunk[b], sub[v], D[b, v])):
            part.append(x)
    ball, vertex, distance = (np.concatenate(x) for x in out)
    rank = np.lexsort((vertex, ball))
    return ball[rank], vertex[rank], distance[rank]


def ball_faces(F: np.ndarray, n: int, ball: np.ndarray, vertex: np.ndarray,
               incidence: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The faces of ``F`` whose three vertices are in the same ball, from the (ball, vertex) pairs of
    :func:`geodesic_balls` (each pair once); ``incidence``: ``vertex_incidence(F, n)``, if built.
    Returns ``(ball (q,), face (q,))``, sorted by ball, then face."""
    count, face = _incident_faces(vertex_incidence(F, n) if incidence is None else incidence, vertex)
    owner = np.repeat(ball, count)
    key, hits = np.unique(owner * len(F) + face, return_counts=True)
    inside = key[hits == 3]
    return inside // len(F), inside % len(F)


def _incident_faces(incidence: tuple, vertex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(count (k,), faces)``: how many faces each of ``vertex (k,)`` has in ``incidence``
    (``vertex_incidence``: CSR pointers and face rows) and those faces, vertex after vertex."""
    ptr, rows = incidence
    count = ptr[vertex + 1] - ptr[vertex]
    offset = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    return count, rows[np.repeat(ptr[vertex], count) + offset]


def ball_euler_characteristics(F: np.ndarray, n: int, ball: np.ndarray, face: np.ndarray, balls: int) -> np.ndarray:
    """``(balls,) int64``: χ = V − E + F of the faces of each ball (:func:`ball_faces`), counting the
    vertices and edges of those faces; 0 faces give χ = 0."""
    _, face_edge = unique_edges(F)

    def distinct(items: np.ndarray, owner: np.ndarray) -> np.ndarray:
        """The number of distinct ``items`` per ball ``owner`` (a sort and a difference)."""
        size = int(items.max(initial=0)) + 1
        key = np.sort(owner * size + items)
        first = np.ones(len(key), dtype=bool)
        first[1:] = key[1:] != key[:-1]
        return np.bincount(key[first] // size, minlength=balls)

    owner3 = np.repeat(ball, 3)
    return (distinct(F[face].ravel(), owner3) - distinct(face_edge[face].ravel(), owner3)
            + np.bincount(ball, minlength=balls)).astype(np.int64)


def handle_patch(F: np.ndarray, n: int, seed: int, vertex: np.ndarray, distance: np.ndarray, radius: float,
                 incidence: tuple | None = None) -> tuple[np.ndarray, float, int] | None:
    """The smallest disk with handles around ``seed``: at each radius ``f · radius`` (f in
    PATCH_FRACTIONS), the faces whose three vertices are among ``vertex`` at ``distance`` below it,
    and of them the face-connected part holding a face of the seed; the first that has one boundary
    loop and genus ≥ 1 (its bowtie vertices split). ``incidence``: ``vertex_incidence(F, n)``, if
    built. Returns ``(faces (k,) int64, radius, genus)`` or None."""
    for f in PATCH_FRACTIONS:
        near = vertex[distance <= f * radius]
        faces = ball_faces(F, n, np.zeros(len(near), dtype=np.int64), near, incidence)[1]
        if len(faces) < 2:
            continue
        _, label = face_components(face_adjacency(F[faces]))
        mine = np.flatnonzero((F[faces] == seed).any(axis=1))
        if len(mine) == 0:
            continue
        part = faces[label == label[mine[0]]]
        Fp, _ = split_nonmanifold_vertices(np.unique(F[part], return_inverse=True)[1].reshape(-1, 3))
        _, _, loops, g, _ = topology_signature(Fp)
        if loops == 1 and g >= 1:
            return part, f * radius, g
    return None


def replace_by_disks(V: np.ndarray, F: np.ndarray, patches: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(V, F)`` with the faces of every patch (vertex-disjoint face sets) removed and each hole this
    leaves (a boundary loop of the rest made of patch vertices only) closed by a fan around the mean
    of its vertices (:func:`~.scan_repair.fill_loops`); vertices no face uses are dropped."""
    cut = np.zeros(len(F), dtype=bool)
    cut[np.concatenate(patches)] = True
    rest = F[~cut]
    in_patch = np.zeros(len(V), dtype=bool)
    in_patch[F[cut].ravel()] = True
    holes = [loop for loop in boundary_loops(rest) if in_patch[loop].all()]
    V2, F2 = fill_loops(V, rest, holes)
    V2, F2, _ = drop_unreferenced(V2, F2)
    return V2, F2


def closes_locally(F: np.ndarray, n: int, patch: np.ndarray, genus: int, incidence: tuple | None = None) -> bool | None:
    """Whether replacing the faces ``patch`` (a disk with ``genus`` handles) by a disk
    (:func:`replace_by_disks`) keeps ``F`` manifold and consistently oriented and lowers its genus by
    ``genus``, decided on the patch and the faces within two vertex rings of it: the edit changes
    nothing outside, so it does so on the whole mesh exactly when this neighbourhood keeps its
    boundary loops and components, stays manifold and oriented and loses ``genus`` (χ is additive
    over the neighbourhood and the rest, which share only the neighbourhood's boundary). None when
    the neighbourhood is not manifold and oriented to begin with (then only a whole-mesh check can
    tell). ``incidence``: ``vertex_incidence(F, n)``, if built."""
    incidence = vertex_incidence(F, n) if incidence is None else incidence
    faces = np.asarray(patch, dtype=np.int64)
    for _ in range(2):
        faces = np.unique(np.concatenate([faces, _incident_faces(incidence, np.unique(F[faces]))[1]]))
    verts, Fs = np.unique(F[faces], return_inverse=True)
    Fs = Fs.reshape(-1, 3)
    before = topology_signature(Fs, len(verts))
    if not (before[0] and before[1]):
        return None
    inside = np.searchsorted(faces, np.asarray(patch, dtype=np.int64))
    Vs = np.zeros((len(verts), 3))        # replace_by_disks only places the fan centres with V
    Vx, Fx = replace_by_disks(Vs, Fs, [inside])
    return topology_signature(Fx, len(Vx)) == (True, True, before[2], before[3] - genus, before[4])


def close_small_handles(V: np.ndarray, F: np.ndarray, radius: float, signature: tuple | None = None):
    """Close the handles of ``(V (n,3), F (m,3))`` that fit inside a geodesic ball of ``radius``
    (see the module docstring). ``signature``: the mesh's
    :func:`~pipeline.geometry.core.topology.topology_signature`, if known; nothing is searched on
    a mesh of genus 0 or with ``radius <= 0``.

    Returns ``(V', F', report)``: ``report["handles_closed"]`` (the genus removed) and
    ``report["handle_radius_max_closed"]`` (the largest patch radius used; 0 when none). The input
    arrays themselves when nothing is closed."""
    V, F = np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64)
    report = {"handles_closed": 0, "handle_radius_max_closed": 0.0}
    sig = topology_signature(F, len(V)) if signature is None else tuple(signature)
    if radius <= 0 or sig[3] <= 0 or not sig[0]:
        return V, F, report
    seeds = ball_seeds(V, F, 0.5 * radius)
    ball, vertex, distance = geodesic_balls(V, F, seeds, radius)
    incidence = vertex_incidence(F, len(V))
    chi = ball_euler_characteristics(F, len(V), *ball_faces(F, len(V), ball, vertex, incidence), len(seeds))
    start = np.searchsorted(ball, np.arange(len(seeds) + 1))
    found = []
    for b in np.flatnonzero(chi <= 0):
        rows = slice(start[b], start[b + 1])
        patch = handle_patch(F, len(V), int(seeds[b]), vertex[rows], distance[rows], radius, incidence)
        if patch is not None:
            found.append(patch)
    # smallest first (ties: the order found), each patch sharing no vertex with one taken before
    taken, used = [], np.zeros(len(V), dtype=bool)
    for faces, r, g in sorted(found, key=lambda t: t[1]):
        if not used[F[faces]].any():
            used[F[faces]] = True
            taken.append((faces, r, g))

    def closes(patches):
        Vx, Fx = replace_by_disks(V, F, [faces for faces, _, _ in patches])
        genus = sig[3] - sum(g for _, _, g in patches)
        return topology_signature(Fx, len(Vx)) == (True, True, sig[2], genus, sig[4]), Vx, Fx

    def closes_alone(patch):
        local = closes_locally(F, len(V), patch[0], patch[2], incidence)
        return closes([patch])[0] if local is None else local

    # each patch is checked on its own neighbourhood first (a whole-mesh check per patch took most of
    # the search on large scans), then the survivors once on the whole mesh
    taken = [patch for patch in taken if closes_alone(patch)]
    ok, V2, F2 = closes(taken) if taken else (False, V, F)
    if taken and not ok:   # the patches spoil each other (not seen): keep those that close alone
        taken = [patch for patch in taken if closes([patch])[0]]
        ok, V2, F2 = closes(taken) if taken else (False, V, F)
    if not ok:
        return V, F, report
    report.update(handles_closed=int(sum(g for _, _, g in taken)),
                  handle_radius_max_closed=float(max(r for _, r, _ in taken)))
    return V2, F2, report
