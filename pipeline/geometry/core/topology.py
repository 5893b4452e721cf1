"""Mesh topology for triangle meshes, vectorised over faces, corners and edges.

Conventions (see ``/work/shared/DESIGN.md``):

* ``V``: ``(n, 3) float64`` vertex positions, ``F``: ``(m, 3) int64`` faces, counter-clockwise
  (seen from outside) = outward normal.
* Corner ``i`` of face ``f`` is vertex ``F[f, i]``; the edge *opposite* corner ``i`` joins
  ``F[f, (i+1)%3]`` and ``F[f, (i+2)%3]`` (libigl convention).  Corner ``i`` is also the
  half-edge ``F[f, (i+1)%3] -> F[f, (i+2)%3]`` of face ``f``.
* Unique edges ``E: (ne, 2) int64`` with ``E[:, 0] < E[:, 1]`` sorted lexicographically.

Nothing here loops in Python over elements, except over boundary loops / components where the
docstring says so.  Nothing here imports a stage.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from pipeline.errors import DegenerateMeshError

__all__ = [
    "as_faces",
    "halfedges",
    "unique_edges",
    "edge_face_corners",
    "edge_faces",
    "edge_face_count",
    "nonmanifold_edges",
    "boundary_edges",
    "boundary_vertex_mask",
    "boundary_loops",
    "VertexStars",
    "vertex_stars",
    "star_corners",
    "valence",
    "vertex_incidence",
    "vertex_fan_count",
    "nonmanifold_vertices",
    "split_nonmanifold_vertices",
    "doubled_faces",
    "graph_components",
    "connected_components",
    "face_adjacency",
    "face_components",
    "euler_characteristic",
    "genus",
    "topology_signature",
    "is_consistently_oriented",
    "orient_consistently",
    "orient_outward",
]


# ---------------------------------------------------------------------------------------------
# basic edges
# ---------------------------------------------------------------------------------------------


def as_faces(F) -> np.ndarray:
    """Return ``F`` as a C-contiguous ``(m, 3) int64`` array (raises ``ValueError`` otherwise)."""
    F = np.ascontiguousarray(np.asarray(F), dtype=np.int64)
    if F.ndim != 2 or (F.size and F.shape[1] != 3):
        if F.size == 0:
            return np.zeros((0, 3), dtype=np.int64)
        raise ValueError(f"faces must have shape (m, 3), got {F.shape}")
    return F.reshape(-1, 3)


def _nverts(F: np.ndarray, n: int | None) -> int:
    if n is None:
        return int(F.max()) + 1 if F.size else 0
    return int(n)


def halfedges(F) -> tuple[np.ndarray, np.ndarray]:
    """Directed half-edges of every corner.

    Returns ``(src, dst)``, each ``(m, 3)``: corner ``i`` of face ``f`` is the half-edge
    ``src[f, i] = F[f, (i+1)%3] -> dst[f, i] = F[f, (i+2)%3]`` (the edge opposite the corner,
    traversed in the face's orientation).
    """
    F = as_faces(F)
    return F[:, [1, 2, 0]], F[:, [2, 0, 1]]


def unique_edges(F) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges and the face-to-edge map.

    Inputs: ``F (m, 3)``.
    Outputs: ``E (ne, 2) int64`` with ``E[:, 0] < E[:, 1]``, rows sorted lexicographically;
    ``face_edge (m, 3) int64`` with ``face_edge[f, i]`` the index in ``E`` of the edge opposite
    corner ``i`` of face ``f`` (i.e. between ``F[f, (i+1)%3]`` and ``F[f, (i+2)%3]``).
    """
    F = as_faces(F)
    m = len(F)
    n = int(F.max()) + 1 if F.size else 1
    # key of the edge opposite each corner, lo * n + hi, built column by column in place
    key = np.empty((m, 3), dtype=np.int64)
    other = np.empty(m, dtype=np.int64)
    for i in range(3):
        a, b = F[:, (i + 1) % 3], F[:, (i + 2) % 3]
        np.minimum(a, b, out=key[:, i])
        key[:, i] *= n
        np.maximum(a, b, out=other)
        key[:, i] += other
    del other
    key = key.ravel()
    # np.unique(key, return_inverse=True) with fewer temporaries: one sort, one scatter
    perm = np.argsort(key)
    sorted_key = key[perm]
    del key
    first = np.empty(len(sorted_key), dtype=bool)
    first[:1] = True
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=first[1:])
    ukey = sorted_key[first]
    rank = np.cumsum(first, out=sorted_key)          # the sorted keys are no longer needed
    rank -= 1
    inverse = np.empty(len(perm), dtype=np.int64)
    inverse[perm] = rank
    E = np.empty((len(ukey), 2), dtype=np.int64)
    np.floor_divide(ukey, n, out=E[:, 0])
    np.remainder(ukey, n, out=E[:, 1])
    return E, inverse.reshape(F.shape)


def edge_face_count(F, edges=None) -> np.ndarray:
    """Number of faces incident to each unique edge of :func:`unique_edges`, ``(ne,) int64``
    (``edges``: a precomputed ``unique_edges(F)``)."""
    E, fe = unique_edges(F) if edges is None else edges
    return np.bincount(fe.ravel(), minlength=len(E)).astype(np.int64)


def nonmanifold_edges(F, edges=None) -> np.ndarray:
    """Indices (into ``unique_edges(F)[0]``) of edges shared by more than two faces (``edges``: a
    precomputed ``unique_edges(F)``)."""
    return np.flatnonzero(edge_face_count(F, edges) > 2)


def edge_face_corners(F, edges=None) -> tuple[np.ndarray, np.ndarray]:
    """Faces on each side of each unique edge and the corner of each face opposite the edge.

    Outputs ``(faces, corners)``, both ``(ne, 2) int64``: column 0 is the face in which the edge
    is traversed ``E[e, 0] -> E[e, 1]``, column 1 the face traversing it ``E[e, 1] -> E[e, 0]``;
    ``-1`` where there is no such face (boundary edges have exactly one of the two).  If both
    faces traverse the edge in the same direction (inconsistent orientation) the lower face index
    goes to column 0 and the other to column 1.  Raises :class:`DegenerateMeshError` if an edge
    has more than two faces (check with :func:`nonmanifold_edges` first).
    """
    F = as_faces(F)
    E, fe = unique_edges(F) if edges is None else edges
    count = np.bincount(fe.ravel(), minlength=len(E))
    if np.any(count > 2):
        bad = np.flatnonzero(count > 2)
        raise DegenerateMeshError(
            f"{len(bad)} edges are shared by more than two faces (first: vertices "
            f"{E[bad[0], 0]}-{E[bad[0], 1]}); remove the extra faces to make the mesh manifold."
        )
    return edge_face_corners_lenient(F, (E, fe))


def edge_faces(F, edges=None) -> np.ndarray:
    """``(ne, 2) int64`` faces of each unique edge; see :func:`edge_face_corners` for the order."""
    return edge_face_corners(F, edges)[0]


# ---------------------------------------------------------------------------------------------
# boundary
# ---------------------------------------------------------------------------------------------


def boundary_edges(F, edges=None) -> np.ndarray:
    """Directed boundary half-edges ``(nb, 2) int64`` (edges with exactly one face).

    Each row ``(a, b)`` is oriented as in its face, so the face lies to the left of ``a -> b``
    when seen from the outside; rows are sorted by ``(a, b)``. ``edges``: a precomputed
    ``unique_edges(F)``.
    """
    F = as_faces(F)
    E, fe = unique_edges(F) if edges is None else edges
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    src, dst = halfedges(F)
    mask = cnt[fe.ravel()] == 1
    B = np.stack([src.ravel()[mask], dst.ravel()[mask]], axis=1)
    if len(B):
        B = B[np.lexsort((B[:, 1], B[:, 0]))]
    return B.astype(np.int64).reshape(-1, 2)


def boundary_vertex_mask(F, n: int | None = None) -> np.ndarray:
    """``(n,) bool``: True at vertices on at least one boundary edge."""
    F = as_faces(F)
    n = _nverts(F, n)
    mask = np.zeros(n, dtype=bool)
    B = boundary_edges(F)
    mask[B.ravel()] = True
    return mask


def boundary_loops(F, edges=None) -> list[np.ndarray]:
    """Boundary loops as ordered vertex arrays, longest first (ties: smallest start vertex).

    Each loop follows the boundary half-edges in the orientation of their faces (surface on the
    left, seen from outside) and starts at its smallest vertex index; the closing edge back to
    the first vertex is implied.  Where every boundary vertex has one outgoing and one incoming
    boundary edge the loops come from :func:`_loops_by_pointer_jumping` (vectorised); otherwise
    a successor array is walked (a Python loop over loops, each walk a loop over its vertices).
    Where the directed successor is missing (inconsistently oriented or non-orientable input,
    e.g. a Möbius strip) the walk continues along the undirected boundary edge instead, so a
    loop is never split.  At a bowtie vertex with several boundary edges one continuation is
    chosen (such meshes are rejected by :mod:`pipeline.io`). ``edges``: a precomputed
    ``unique_edges(F)``.
    """
    F = as_faces(F)
    B = boundary_edges(F, edges)
    if len(B) == 0:
        return []
    loops = _loops_by_pointer_jumping(B)          # already in that order
    if loops is None:
        loops = _walk_boundary(B)
        loops.sort(key=lambda a: (-len(a), int(a[0])))
    return loops


def _loops_by_pointer_jumping(B: np.ndarray) -> list[np.ndarray] | None:
    """The loops of the directed boundary edges ``B`` (each starting at its smallest vertex), or
    None when some vertex has other than one outgoing and one incoming boundary edge (a pinch).

    Pointer jumping over the successor map of the edges finds each loop's smallest vertex in
    O(log k) vectorised rounds; with each loop opened before that vertex, a second round of
    jumping gives every vertex its rank along the loop. The loops come longest first (ties: smallest
    start vertex), the order of :func:`boundary_loops`."""
    a, b = B[:, 0], B[:, 1]
    n = int(B.max()) + 1
    if np.bincount(a, minlength=n).max() > 1 or np.bincount(b, minlength=n).max() > 1:
        return None
    row = np.full(n, -1, dtype=np.int64)
    row[a] = np.arange(len(a))
    nxt = row[b]                                   # row of the successor edge
    if (nxt < 0).any():
        return None                                # an open chain (inconsistent orientation)
    first, jump = a.copy(), nxt.copy()
    for _ in range(int(np.ceil(np.log2(len(a)))) + 1):
        first = np.minimum(first, first[jump])
        jump = jump[jump]
    cut = np.where(a[nxt] == first, -1, nxt)      # open each loop before its smallest vertex
    rank = (cut >= 0).astype(np.int64)
    jump = cut.copy()
    while (jump >= 0).any():
        ok = np.flatnonzero(jump >= 0)
        rank[ok] += rank[jump[ok]]
        jump[ok] = jump[jump[ok]]
    order = np.lexsort((-rank, first))
    verts, loop_of = a[order].astype(np.int64), first[order]
    starts = np.flatnonzero(np.r_[True, loop_of[1:] != loop_of[:-1]])
    ends = np.r_[starts[1:], len(verts)]
    by_size = np.lexsort((verts[starts], starts - ends))  # longest first, ties by smallest start vertex
    return [verts[starts[i]:ends[i]] for i in by_size.tolist()]


def _walk_boundary(B: np.ndarray) -> list[np.ndarray]:
    """The loops of the directed boundary edges ``B`` by walking them one vertex at a time (the
    general case of :func:`boundary_loops`: pinches, inconsistent orientation)."""
    n = int(B.max()) + 1
    succ = np.full(n, -1, dtype=np.int64)
    succ[B[:, 0]] = B[:, 1]
    # up to two undirected boundary neighbours per vertex
    U = np.concatenate([B, B[:, ::-1]])
    U = U[np.lexsort((U[:, 1], U[:, 0]))]
    start_of = np.searchsorted(U[:, 0], np.arange(n))
    end_of = np.searchsorted(U[:, 0], np.arange(n), side="right")
    nb_a = np.where(end_of > start_of, U[np.minimum(start_of, len(U) - 1), 1], -1)
    nb_b = np.where(end_of - start_of > 1, U[np.minimum(start_of + 1, len(U) - 1), 1], -1)
    loops: list[np.ndarray] = []
    succ_l, na, nb_ = succ.tolist(), nb_a.tolist(), nb_b.tolist()
    vis = [False] * n
    for start in np.unique(B).tolist():
        if vis[start]:
            continue
        loop = [start]
        vis[start] = True
        prev, v = -1, start
        while True:
            cand = succ_l[v]
            if cand < 0 or (vis[cand] and cand != start) or cand == prev:
                cand = -1
                for w in (na[v], nb_[v]):
                    if w >= 0 and w != prev and (not vis[w] or (w == start and len(loop) > 2)):
                        cand = w
                        break
            if cand < 0 or cand == start:
                break
            loop.append(cand)
            vis[cand] = True
            prev, v = v, cand
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


# ---------------------------------------------------------------------------------------------
# vertex stars
# ---------------------------------------------------------------------------------------------


class VertexStars(NamedTuple):
    """Faces around each vertex in counter-clockwise order (CSR layout).

    ``faces[ptr[v]:ptr[v+1]]`` are the faces around vertex ``v``; ``vertices[ptr[v]:ptr[v+1]]``
    are, for each of those faces, the vertex following ``v`` in that face (``F[f, (i+1)%3]`` where
    ``F[f, i] == v``), i.e. the first edge of the face when turning counter-clockwise about ``v``.
    Consecutive faces share the edge ``(v, vertices[k+1])``.  For a boundary vertex the fan starts
    at the face whose edge ``v -> vertices[ptr[v]]`` is a boundary edge; the last neighbour of
    the open ring is ``F[f_last, (i+2)%3]`` (see :func:`star_corners`).  A non-manifold (bowtie)
    vertex lists its fans one after the other.
    """

    ptr: np.ndarray
    faces: np.ndarray
    vertices: np.ndarray


def _corner_fans(F: np.ndarray, n: int):
    """Corner successor graph: ``nxt[c]`` is the next corner counter-clockwise around its vertex.

    Corner ``c = 3 f + i`` at vertex ``v = F[f, i]``; its face has edges ``v -> a`` and ``b -> v``
    (``a = F[f,(i+1)%3]``, ``b = F[f,(i+2)%3]``).  The next face counter-clockwise about ``v`` is
    the one holding the half-edge ``v -> b``.  Returns ``(nxt, prv)`` with ``-1`` where absent.
    """
    m = len(F)
    v = F.ravel()
    a = F[:, [1, 2, 0]].ravel()
    b = F[:, [2, 0, 1]].ravel()
    # outgoing half-edge of each corner: v -> a
    key_out = v * n + a
    order = np.argsort(key_out, kind="stable")
    sorted_keys = key_out[order]

    def lookup(keys):
        pos = np.searchsorted(sorted_keys, keys)
        pos = np.minimum(pos, len(sorted_keys) - 1) if len(sorted_keys) else pos
        found = (sorted_keys[pos] == keys) if len(sorted_keys) else np.zeros(len(keys), bool)
        return np.where(found, order[pos] if len(order) else -1, -1)

    nxt = lookup(v * n + b)  # corner whose outgoing edge is v -> b
    nxt = np.asarray(nxt, dtype=np.int64)
    prv = np.full(3 * m, -1, dtype=np.int64)
    has = nxt >= 0
    prv[nxt[has]] = np.flatnonzero(has)
    # keep nxt / prv mutually consistent when the lookup is ambiguous (non-manifold input)
    ok = np.zeros(3 * m, dtype=bool)
    ok[has] = prv[nxt[has]] == np.flatnonzero(has)
    nxt = np.where(ok, nxt, -1)
    prv = np.full(3 * m, -1, dtype=np.int64)
    prv[nxt[nxt >= 0]] = np.flatnonzero(nxt >= 0)
    return nxt, prv


def _fan_labels(nxt: np.ndarray) -> tuple[int, np.ndarray]:
    c = len(nxt)
    has = nxt >= 0
    G = sp.coo_matrix(
        (np.ones(int(has.sum())), (np.flatnonzero(has), nxt[has])), shape=(c, c)
    ).tocsr()
    return csgraph.connected_components(G, directed=True, connection="weak")


def vertex_fan_count(F, n: int | None = None, edges=None) -> np.ndarray:
    """``(n,) int64`` number of face fans (corner-adjacency components) around each vertex.

    1 for an ordinary vertex, 0 for an unreferenced vertex, > 1 for a bowtie vertex.  Requires
    consistent orientation (an inconsistently oriented fan is split into pieces).  On a consistently
    oriented mesh without edges of more than two faces or faces with a repeated vertex the fans come
    from the faces across each edge (``edges``: a precomputed ``unique_edges(F)``) and are counted by
    pointer jumping (:func:`_fan_count_by_twins`); otherwise as components of :func:`_corner_fans`' graph.
    """
    F = as_faces(F)
    n = _nverts(F, n)
    proper = not np.any((F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0]))
    if len(F) and proper and 3 * len(F) < 2**31:
        E, fe = unique_edges(F) if edges is None else edges
        if np.bincount(fe.ravel(), minlength=len(E)).max() <= 2:
            count = _fan_count_by_twins(F, n, fe)
            if count is not None:
                return count
    nxt, _ = _corner_fans(F, n)
    ncomp, lab = _fan_labels(nxt)
    vert_of_comp = np.zeros(ncomp, dtype=np.int64)
    vert_of_comp[lab] = F.ravel()
    return np.bincount(vert_of_comp, minlength=n).astype(np.int64)


def _fan_count_by_twins(F: np.ndarray, n: int, fe: np.ndarray) -> np.ndarray | None:
    """:func:`vertex_fan_count` of a mesh without faces with a repeated vertex whose edges have at
    most two faces (``fe`` from :func:`unique_edges`), or None if it is not consistently oriented
    (an edge traversed twice the same way). The corner ``3f+i`` at ``v`` is followed, counter-
    clockwise, by the corner at ``v`` of the face across its incoming edge (the edge opposite corner
    ``i+1``): the corner :func:`_corner_fans` finds by its outgoing half-edge, unique here. So the
    corner before ``c`` is ``pred(twin(pred(c)))``, ``pred`` the previous corner of the face and
    ``twin`` the other corner opposite the same edge. Fans are the paths and cycles of that map; each
    is represented by its head (a corner without predecessor) or, for a cycle, its smallest corner,
    found by pointer jumping (``O(log valence)`` vectorised rounds); the fans of a vertex are its
    representatives."""
    m = len(F)
    nc = 3 * m
    corner = np.arange(nc, dtype=np.int32)
    e = fe.ravel()
    lo = np.full(int(e.max()) + 1, nc, dtype=np.int32)
    hi = np.full(len(lo), -1, dtype=np.int32)
    np.minimum.at(lo, e, corner)
    np.maximum.at(hi, e, corner)
    twin = lo[e]                                   # the other corner of the edge (itself if none)
    np.copyto(twin, hi[e], where=twin == corner)
    del lo, hi
    forward = np.empty((m, 3), dtype=bool)         # the corner's half-edge runs from low to high index
    for i in range(3):
        np.less(F[:, (i + 1) % 3], F[:, (i + 2) % 3], out=forward[:, i])
    forward = forward.ravel()
    paired = twin != corner
    if np.any(forward[paired] == forward[twin[paired]]):   # both faces traverse the edge the same way
        return None
    del paired, forward
    pred = corner.reshape(m, 3)[:, [2, 0, 1]].ravel()
    t = twin[pred]
    del twin
    jump = pred[t]                                 # the corner before each corner ...
    head = t == pred                               # ... but for the first corner of a path
    del t, pred
    jump[head] = corner[head]
    low = corner.copy()
    longest = int(np.bincount(F.ravel()).max())    # no fan has more corners than its vertex
    for _ in range(int(np.ceil(np.log2(max(longest, 2))))):
        np.minimum(low, low[jump], out=low)
        jump = jump[jump]
    # now (2^rounds >= longest fan) every corner of a path jumps to its head, and every corner of a
    # cycle knows the cycle's smallest corner
    rep = np.where(head[jump], jump, low) == corner
    return np.bincount(F.ravel()[rep], minlength=n).astype(np.int64)


def nonmanifold_vertices(F, n: int | None = None, edges=None) -> np.ndarray:
    """Indices of bowtie vertices: vertices whose faces form more than one fan (``edges``: a
    precomputed ``unique_edges(F)``)."""
    return np.flatnonzero(vertex_fan_count(F, n, edges) > 1)


def split_nonmanifold_vertices(F, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Give every face fan of a bowtie vertex a vertex of its own (the surfaces that touched at one
    point then only share a position).

    Input: ``F`` (m, 3), consistently oriented, no edge with more than two faces (as
    :func:`vertex_fan_count` requires); ``n`` the vertex count.  Fans are the components of the corner
    successor graph of :func:`_corner_fans`.  Output ``(F2, source)``: ``F2`` (m, 3) where the fan of each
    vertex holding its lowest corner keeps the vertex's index and every further fan gets a new index
    ``n, n+1, ...`` (in order of vertex, then lowest corner: deterministic); ``source`` (n2,) the old
    vertex of each new index, so positions are ``V[source]``.  A mesh without bowties is returned
    unchanged with ``source = arange(n)``.
    """
    F = as_faces(F)
    n = _nverts(F, n)
    nc = 3 * len(F)
    nxt, _ = _corner_fans(F, n)
    nfan, lab = _fan_labels(nxt)
    verts = F.ravel()
    first = np.full(nfan, nc, dtype=np.int64)
    np.minimum.at(first, lab, np.arange(nc, dtype=np.int64))
    fan_vert = verts[first]
    order = np.lexsort((first, fan_vert))
    sorted_vert = fan_vert[order]
    keeps = np.ones(nfan, dtype=bool)
    keeps[1:] = sorted_vert[1:] != sorted_vert[:-1]
    extra = order[~keeps]
    new_index = np.empty(nfan, dtype=np.int64)
    new_index[order[keeps]] = sorted_vert[keeps]
    new_index[extra] = n + np.arange(len(extra), dtype=np.int64)
    source = np.concatenate([np.arange(n, dtype=np.int64), fan_vert[extra]])
    return new_index[lab].reshape(-1, 3), source


def doubled_faces(F) -> int:
    """Number of faces on the same three vertices as another face (in any order), beyond the first of
    each set.  On an edge-manifold mesh two such faces are a closed two-face "pillow": a degenerate
    component that :func:`topology_signature` counts as a sphere.  Input ``F`` (m, 3); output an int."""
    F = as_faces(F)
    if len(F) < 2:
        return 0
    S = np.sort(F, axis=1)
    S = S[np.lexsort((S[:, 2], S[:, 1], S[:, 0]))]
    return int(np.all(S[1:] == S[:-1], axis=1).sum())


def vertex_stars(F, n: int | None = None) -> VertexStars:
    """Faces around every vertex in cyclic counter-clockwise order, see :class:`VertexStars`.

    Vectorised: fans are the components of the corner successor graph; cycles (interior vertices)
    are cut at their smallest corner, then corners are ranked along each fan by pointer jumping
    (``O(log valence)`` numpy passes) and sorted by ``(vertex, fan, rank)``.
    """
    F = as_faces(F)
    n = _nverts(F, n)
    m = len(F)
    nc = 3 * m
    nxt, prv = _corner_fans(F, n)
    ncomp, lab = _fan_labels(nxt)
    # a fan with no head (corner without predecessor) is a cycle: cut it before its min corner
    is_head = prv < 0
    comp_has_head = np.zeros(ncomp, dtype=bool)
    comp_has_head[lab[is_head]] = True
    comp_min = np.full(ncomp, nc, dtype=np.int64)
    np.minimum.at(comp_min, lab, np.arange(nc, dtype=np.int64))
    cyc_heads = comp_min[~comp_has_head]
    nxt = nxt.copy()
    nxt[prv[cyc_heads]] = -1
    # list ranking: distance from each corner to the tail of its fan
    tail = nxt < 0
    ptr = np.where(tail, np.arange(nc, dtype=np.int64), nxt)
    dist = np.where(tail, 0, 1).astype(np.int64)
    while True:
        nptr = ptr[ptr]
        if np.array_equal(nptr, ptr):
            break
        dist = dist + dist[ptr]
        ptr = nptr
    verts = F.ravel()
    order = np.lexsort((-dist, lab, verts))
    counts = np.bincount(verts, minlength=n)
    vptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=vptr[1:])
    faces = (order // 3).astype(np.int64)
    corner = order % 3
    nbr = F[faces, (corner + 1) % 3]
    return VertexStars(vptr, faces, nbr.astype(np.int64))


def star_corners(F, stars: VertexStars) -> np.ndarray:
    """Corner index (0, 1, 2) of the star's centre vertex in each face of ``stars.faces``."""
    F = as_faces(F)
    n = len(stars.ptr) - 1
    centre = np.repeat(np.arange(n, dtype=np.int64), np.diff(stars.ptr))
    return np.argmax(F[stars.faces] == centre[:, None], axis=1).astype(np.int64)


def valence(F, n: int | None = None) -> np.ndarray:
    """``(n,) int64`` number of distinct neighbouring vertices (edges) at each vertex."""
    F = as_faces(F)
    n = _nverts(F, n)
    E, _ = unique_edges(F)
    return np.bincount(E.ravel(), minlength=n).astype(np.int64)


def vertex_rings(F, n: int | None = None, rings: int = 1) -> sp.csr_matrix:
    """``(n, n)`` sparse: a nonzero at ``(v, u)`` when ``u`` lies within ``rings`` mesh edges of ``v``
    (``v`` itself included; 1: the one-ring).  Only the pattern is meant: the values count paths."""
    F = as_faces(F)
    n = _nverts(F, n)
    E, _ = unique_edges(F)
    one = sp.csr_matrix((np.ones(2 * len(E) + n), (np.r_[E[:, 0], E[:, 1], np.arange(n)],
                                                    np.r_[E[:, 1], E[:, 0], np.arange(n)])), shape=(n, n))
    reach = one
    for _ in range(rings - 1):
        reach = reach @ one
    return reach.tocsr()


def vertex_incidence(idx, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex -> row incidence of an index array, in CSR form (``igl.vertex_triangle_adjacency``).

    Inputs: ``idx (p, d) int64`` rows of vertex indices (faces ``d = 3``, edges ``d = 2``), ``n``
    the vertex count.  Outputs ``(ptr (n+1,), rows (p·d,))``: the rows containing vertex ``v`` are
    ``rows[ptr[v]:ptr[v+1]]``, ascending (a row holding ``v`` twice is listed twice).
    """
    idx = np.asarray(idx)
    flat = idx.ravel()
    row = np.repeat(np.arange(len(idx), dtype=np.int64), idx.shape[1])
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=ptr[1:])
    return ptr, row[order]


# ---------------------------------------------------------------------------------------------
# components and topology
# ---------------------------------------------------------------------------------------------


def graph_components(n: int, pairs) -> tuple[int, np.ndarray]:
    """Connected components of the undirected graph on nodes ``0..n-1`` with edges ``pairs (k,2)``:
    ``(count, labels (n,))``, labels as :func:`scipy.sparse.csgraph.connected_components` gives them."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    G = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    count, labels = csgraph.connected_components(G, directed=False)
    return int(count), labels.astype(np.int64)


def connected_components(F, n: int | None = None) -> tuple[int, np.ndarray, np.ndarray]:
    """Edge-connected components of the surface.

    Outputs ``(count, vertex_labels (n,), face_labels (m,))``.  Components are numbered
    ``0..count-1`` in order of their smallest face index; unreferenced vertices get label ``-1``
    and are not counted.  (Two parts touching at one vertex only form ONE component.)
    """
    F = as_faces(F)
    n = _nverts(F, n)
    m = len(F)
    if m == 0:
        return 0, np.full(n, -1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    _, lab = graph_components(n, np.concatenate([F[:, [0, 1]], F[:, [1, 2]]]))
    flab = lab[F[:, 0]]
    first = np.full(lab.max() + 1, m, dtype=np.int64)
    np.minimum.at(first, flab, np.arange(m))
    used = np.flatnonzero(first < m)
    rank = np.full(lab.max() + 1, -1, dtype=np.int64)
    rank[used[np.argsort(first[used])]] = np.arange(len(used))
    return len(used), rank[lab], rank[flab]


def face_adjacency(F) -> np.ndarray:
    """``(m,3)`` the face across the edge opposite corner ``i`` of each face, -1 on the boundary."""
    F = as_faces(F)
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    other = ef[fe]                                   # (m,3,2) both faces of each corner's edge
    me = np.arange(len(F))[:, None]
    return np.where(other[:, :, 0] == me, other[:, :, 1], other[:, :, 0])


def face_components(adjacency: np.ndarray, mask: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Components of the faces joined across shared edges (``adjacency`` from :func:`face_adjacency`),
    only through faces in ``mask`` when given: ``(count, labels (m,))``, label ``-1`` outside the mask
    (count includes only masked faces' components)."""
    m = len(adjacency)
    mask = np.ones(m, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    f = np.repeat(np.arange(m), 3)
    g = np.asarray(adjacency).ravel()
    keep = (g >= 0) & mask[f] & mask[np.maximum(g, 0)]
    _, lab = graph_components(m, np.stack([f[keep], g[keep]], axis=1))
    count = len(np.unique(lab[mask]))
    return count, np.where(mask, lab, -1)


def euler_characteristic(F, n: int | None = None, components=None, edges=None) -> np.ndarray:
    """``(count,) int64`` χ = V − E + F of each component of :func:`connected_components`
    (``components``: a precomputed ``connected_components(F, n)``, ``edges``: a precomputed
    ``unique_edges(F)``)."""
    F = as_faces(F)
    n = _nverts(F, n)
    count, vl, fl = connected_components(F, n) if components is None else components
    if count == 0:
        return np.zeros(0, dtype=np.int64)
    E, _ = unique_edges(F) if edges is None else edges
    nv = np.bincount(vl[vl >= 0], minlength=count)
    ne = np.bincount(vl[E[:, 0]], minlength=count)
    nf = np.bincount(fl, minlength=count)
    return (nv - ne + nf).astype(np.int64)


def boundary_loop_count(F, n: int | None = None, components=None, edges=None) -> np.ndarray:
    """``(count,) int64`` number of boundary loops of each component (``components``: a precomputed
    ``connected_components(F, n)``, ``edges``: a precomputed ``unique_edges(F)``)."""
    F = as_faces(F)
    n = _nverts(F, n)
    count, vl, _ = connected_components(F, n) if components is None else components
    loops = boundary_loops(F, edges)
    starts = np.asarray([lp[0] for lp in loops], dtype=np.int64)
    return np.bincount(vl[starts], minlength=count).astype(np.int64)


def genus(F, n: int | None = None, components=None, edges=None) -> np.ndarray:
    """``(count,) int64`` genus of each component, from χ = 2 − 2g − b (b = boundary loops).

    Meaningful for orientable manifold components. ``components``, ``edges``: precomputed
    ``connected_components(F, n)`` and ``unique_edges(F)``.
    """
    F = as_faces(F)
    n = _nverts(F, n)
    if components is None:
        components = connected_components(F, n)
    if edges is None:
        edges = unique_edges(F)
    chi = euler_characteristic(F, n, components, edges)
    b = boundary_loop_count(F, n, components, edges)
    return ((2 - chi - b) // 2).astype(np.int64)


def topology_signature(F, n: int | None = None) -> tuple[bool, bool, int, int, int]:
    """What a topology-preserving edit (decimation, remeshing) keeps: ``(manifold, consistently
    oriented, boundary loops, genus, components)``.

    ``manifold``: no edge with more than two faces and no bowtie vertex (:func:`nonmanifold_vertices`,
    counted whatever the orientation); ``genus`` is the sum of the per-component genera of
    :func:`genus` (χ = 2 − 2g − b); ``genus`` and ``components`` (of :func:`connected_components`)
    are −1 when some edge has more than two faces. The edges and components are computed once.
    """
    F = as_faces(F)
    n = _nverts(F, n)
    edges = unique_edges(F)
    edge_manifold = len(nonmanifold_edges(F, edges)) == 0
    manifold = edge_manifold and len(nonmanifold_vertices(F, n, edges)) == 0
    loops = len(boundary_loops(F, edges))
    if edge_manifold:
        components = connected_components(F, n)
        g, comps = int(genus(F, n, components, edges).sum()), components[0]
    else:
        g, comps = -1, -1
    return bool(manifold), is_consistently_oriented(F), int(loops), g, int(comps)


def is_consistently_oriented(F) -> bool:
    """True if no directed half-edge occurs twice, i.e. every interior manifold edge is traversed
    in opposite directions by its two faces."""
    F = as_faces(F)
    if len(F) == 0:
        return True
    src, dst = halfedges(F)
    n = int(F.max()) + 1
    key = np.sort(src.ravel() * n + dst.ravel())
    return not bool(np.any(key[1:] == key[:-1]))


def orient_consistently(F) -> tuple[np.ndarray, bool]:
    """Flip faces so that each edge-connected component is consistently oriented.

    Builds the face-adjacency graph over manifold edges with parity 1 where the two faces
    traverse the shared edge in the same direction; a single breadth-first traversal from a
    virtual root joined to one face per component gives a spanning forest; the flip of each face
    is the XOR of parities along its tree path (pointer jumping).  The face of smallest index in
    each component keeps its orientation.

    Outputs ``(F_oriented, orientable)``; ``orientable`` is False if some non-tree edge violates
    the parity (Möbius strip, Klein bottle) — the returned faces are then only partially fixed.
    Edges with more than two faces are ignored.
    """
    F = as_faces(F)
    m = len(F)
    if m == 0 or is_consistently_oriented(F):
        return F.copy(), True
    faces, _ = edge_face_corners_lenient(F)
    E, fe = unique_edges(F)
    count = np.bincount(fe.ravel(), minlength=len(E))
    inner = (faces[:, 0] >= 0) & (faces[:, 1] >= 0) & (count == 2)
    f0, f1 = faces[inner, 0], faces[inner, 1]
    src, _ = halfedges(F)
    # direction of the edge within each face: True if traversed E0 -> E1
    e_in = np.flatnonzero(inner)
    d0 = _traverses_forward(F, src, fe, E, f0, e_in)
    d1 = _traverses_forward(F, src, fe, E, f1, e_in)
    parity = (d0 == d1).astype(np.int64)  # same direction -> one of them must flip
    root = m
    _, fl = _face_components(m, f0, f1)
    _, firsts = np.unique(fl, return_index=True)
    # one graph edge per face pair (two faces sharing several edges -> keep the first parity;
    # a conflict among them is caught by the final check over all edges)
    lo, hi = np.minimum(f0, f1), np.maximum(f0, f1)
    _, uniq = np.unique(lo * (m + 1) + hi, return_index=True)
    g0, g1, gp = f0[uniq], f1[uniq], parity[uniq]
    rows = np.concatenate([g0, g1, np.full(len(firsts), root), firsts])
    cols = np.concatenate([g1, g0, firsts, np.full(len(firsts), root)])
    vals = np.concatenate([gp + 1, gp + 1, np.ones(2 * len(firsts), dtype=np.int64)])
    G = sp.coo_matrix((vals, (rows, cols)), shape=(m + 1, m + 1)).tocsr()
    _, pred = csgraph.breadth_first_order(G, root, directed=False, return_predecessors=True)
    pred = pred.astype(np.int64)
    pred[root] = root
    pred[pred < 0] = root
    nodes = np.arange(m + 1)
    par = np.asarray(G[nodes, pred]).ravel().astype(np.int64) - 1
    par[root] = 0
    par = np.maximum(par, 0) % 2
    p = pred.copy()
    flip = par.copy()
    while True:
        if np.all(p == root):
            break
        flip = flip ^ flip[p]
        p = p[p]
    flip = flip[:m].astype(bool)
    ok = bool(np.all((flip[f0] ^ flip[f1]).astype(np.int64) == parity))
    Fo = F.copy()
    Fo[flip] = Fo[flip][:, [0, 2, 1]]
    return Fo, ok


def _traverses_forward(F, src, fe, E, f, e):
    """For faces ``f`` and edges ``e`` (paired), True where ``f`` traverses ``E[e,0] -> E[e,1]``."""
    corner = np.argmax(fe[f] == e[:, None], axis=1)
    return src[f, corner] == E[e, 0]


def _face_components(m, f0, f1):
    G = sp.coo_matrix((np.ones(len(f0)), (f0, f1)), shape=(m, m)).tocsr()
    return csgraph.connected_components(G, directed=False)


def edge_face_corners_lenient(F, edges=None) -> tuple[np.ndarray, np.ndarray]:
    """Like :func:`edge_face_corners` but, at edges with more than two faces, keeps only the
    first two faces by index (and marks nothing); for repair code that must not raise.
    ``edges`` may pass a precomputed ``unique_edges(F)``."""
    F = as_faces(F)
    E, fe = unique_edges(F) if edges is None else edges
    ne = len(E)
    src, _ = halfedges(F)
    e = fe.ravel()
    backward = (src.ravel() != E[e, 0]).astype(np.int64)
    count = np.bincount(e, minlength=ne)
    order = np.argsort(2 * e + backward, kind="stable")  # by edge, forward first, then face
    e_s = e[order]
    start = np.searchsorted(e_s, e_s, side="left")
    rank = np.arange(len(order)) - start
    keep = rank < 2
    col = np.where(count[e_s] == 1, backward[order], rank)
    faces = np.full((ne, 2), -1, dtype=np.int64)
    corners = np.full((ne, 2), -1, dtype=np.int64)
    faces[e_s[keep], col[keep]] = order[keep] // 3
    corners[e_s[keep], col[keep]] = order[keep] % 3
    return faces, corners


def orient_outward(V, F, components=None, edges=None) -> tuple[np.ndarray, np.ndarray]:
    """Flip every closed component with negative signed volume so normals point outward.

    Inputs: ``V (n,3)``, consistently oriented ``F (m,3)``; optionally precomputed
    ``components = connected_components(F, len(V))`` and ``edges = unique_edges(F)``.  Signed volume
    of a component ``= (1/6) Σ_f x_a · (x_b × x_c)``.  Open components are left as they are.
    Outputs ``(F_new, flipped_components)`` (indices of the components that were flipped).
    """
    V = np.asarray(V, dtype=np.float64)
    F = as_faces(F)
    n = len(V)
    components = connected_components(F, n) if components is None else components
    count, _, fl = components
    if count == 0:
        return F.copy(), np.zeros(0, dtype=np.int64)
    closed = boundary_loop_count(F, n, components, edges) == 0
    Fo = F.copy()
    if not closed.any():
        return Fo, np.zeros(0, dtype=np.int64)
    inside = closed[fl]                 # the faces of closed components (summed in the same order)
    Fc = F[inside] if not inside.all() else F
    a, b, c = V[Fc[:, 0]], V[Fc[:, 1]], V[Fc[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    cvol = np.bincount(fl[inside], weights=vol, minlength=count)
    flip = closed & (cvol < 0)
    fm = flip[fl]
    Fo[fm] = Fo[fm][:, [0, 2, 1]]
    return Fo, np.flatnonzero(flip).astype(np.int64)
