"""Exact cutter-against-model collision checks: how deep a triangle mesh enters a flat-ended cylinder.

A cylindrical cutter is its axis segment from the ``tip`` over ``length`` along the unit ``axis`` and
its ``radius``.  The model (the developed mesh, in mm) penetrates it by

    depth = radius − min { |x − line| : x on a triangle,  0 <= (x − tip)·axis <= length },

the radius minus the smallest distance to the axis line of the mesh points inside the cutter's slab
(between its two end planes): the flat-ended cylinder itself, not a capsule around the segment.  The
minimum is exact (:func:`axis_distance_in_slab`): each triangle is clipped to the slab, the clipped
polygon projected onto the plane across the axis, where the distance to the line is the distance to
the origin: zero when the origin is inside the (convex) projected polygon, else the nearest of its
edges.

Candidate triangles come from their bounding balls (:class:`TriangleSpheres`: centroid, largest
centroid-to-corner distance), grouped in size classes of a factor two with one uniform grid of
centroids per class; each axis segment visits the grid cells near it once and keeps the balls within
the reach (:mod:`pipeline.fabrication.ball_grid`); the distances of the (position, triangle) pairs
are one compiled loop (:mod:`pipeline.fabrication.slab_kernel`).

Where the model enters is reported too (:class:`Penetration`): the position's own patch (the mesh
bulging past the straight ruling), the patch's surroundings (triangles joined to the patch through
triangles near the cutter) or a remote part of the model (another part the cutter runs into).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class TriangleSpheres:
    """Bounding balls of the triangles ``V[F]`` in size classes of a factor two, each binned in a
    uniform grid (:class:`~pipeline.fabrication.ball_grid.BallGrid`, one per class and reach, built
    when first asked for): the candidate search of :func:`cutter_penetration`."""

    def __init__(self, V: np.ndarray, F: np.ndarray):
        T = np.asarray(V, float)[np.asarray(F, np.int64)]
        self.T = T
        self.centers = T.mean(axis=1)
        self.radii = np.linalg.norm(T - self.centers[:, None, :], axis=2).max(axis=1)
        rmax = max(float(self.radii.max(initial=0.0)), 1e-300)
        cls = np.floor(np.log2(np.maximum(self.radii, rmax * 1e-6) / rmax)).astype(np.int64)
        self.classes = [np.flatnonzero(cls == c) for c in np.unique(cls)]
        self._grids: dict = {}

    def _grid(self, c: int, reach: float):
        from pipeline.fabrication.ball_grid import BallGrid

        key = (c, reach)
        if key not in self._grids:
            idx = self.classes[c]
            self._grids[key] = BallGrid(self.centers[idx], self.radii[idx], reach)
        return self._grids[key]

    def near_segments(self, P0: np.ndarray, P1: np.ndarray, reach: float) -> tuple[np.ndarray, np.ndarray]:
        """``(segment, triangle)`` index pairs, sorted, of the triangles whose bounding ball comes within
        ``reach`` of the segment ``[P0[i], P1[i]]`` (every triangle that has a point within ``reach``
        of a segment is among them)."""
        P0, P1 = np.asarray(P0, float), np.asarray(P1, float)
        if not len(P0) or not len(self.T):
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        reach = max(float(reach), 1e-12)
        keys = []
        for c, idx in enumerate(self.classes):
            si, bi = self._grid(c, reach).near(P0, P1, reach)
            keys.append(si * len(self.T) + idx[bi])
        key = np.sort(np.concatenate(keys))
        return key // len(self.T), key % len(self.T)


def axis_distance_in_slab(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Smallest distance from the axis line ``tip[i] + t axis[i]`` to the points of triangle ``T[i]``
    with ``0 <= t <= length[i]`` (``inf`` when the triangle misses the slab): zero when the triangle
    clipped to the slab and projected across the axis contains the axis, else its nearest edge
    (:func:`pipeline.fabrication.slab_kernel.pair_axis_distances`)."""
    from pipeline.fabrication.slab_kernel import pair_axis_distances

    rows = np.arange(len(T), dtype=np.int64)
    return pair_axis_distances(np.ascontiguousarray(tip, dtype=float), np.ascontiguousarray(axis, dtype=float),
                               np.ascontiguousarray(length, dtype=float), np.ascontiguousarray(T, dtype=float),
                               rows, rows)


class Penetration(NamedTuple):
    """Per cutter position: ``depth`` (mm the model enters the cutter, 0 when clear) and the triangle
    entering deepest (``face``, -1 when none does); the same split by where the triangles are:
    ``depth_own`` of the triangles with the position's own label (its patch), ``depth_near`` of the
    others joined to those through triangles within the connection reach of the axis (the patch's
    surroundings), ``depth_remote`` of the rest (another part of the model)."""

    depth: np.ndarray
    face: np.ndarray
    depth_own: np.ndarray
    depth_near: np.ndarray
    depth_remote: np.ndarray


def clear_penetration(t: int) -> Penetration:
    """A :class:`Penetration` of ``t`` positions none of which the model enters (no check made)."""
    z = np.zeros(t)
    return Penetration(z, np.full(t, -1, np.int64), z, z, z)


def pair_distances(tip, axis, length, spheres: TriangleSpheres, si: np.ndarray, fi: np.ndarray) -> np.ndarray:
    """:func:`axis_distance_in_slab` of every (position ``si``, triangle ``fi``) pair."""
    from pipeline.fabrication.slab_kernel import pair_axis_distances

    return pair_axis_distances(np.ascontiguousarray(tip, dtype=float), np.ascontiguousarray(axis, dtype=float),
                               np.ascontiguousarray(length, dtype=float), spheres.T,
                               np.ascontiguousarray(si, dtype=np.int64), np.ascontiguousarray(fi, dtype=np.int64))


def joined_to_own(si: np.ndarray, fi: np.ndarray, own: np.ndarray, adjacency: np.ndarray, m: int) -> np.ndarray:
    """Per (position, triangle) pair, sorted by ``si * m + fi``: True when the triangle is joined to a
    triangle of ``own`` pairs of the same position through edge-adjacent triangles (``adjacency (m,3)``,
    -1 on the boundary) that are all among the position's pairs."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    key = si * m + fi
    nb = adjacency[fi]                                                      # (k,3)
    k2 = si[:, None] * m + np.where(nb >= 0, nb, 0)
    j = np.minimum(np.searchsorted(key, k2), len(key) - 1)
    ok = (nb >= 0) & (key[j] == k2)
    rows = np.repeat(np.arange(len(key)), 3)[ok.ravel()]
    g = coo_matrix((np.ones(len(rows)), (rows, j.ravel()[ok.ravel()])), shape=(len(key), len(key)))
    _, comp = connected_components(g, directed=False)
    has_own = np.zeros(comp.max() + 1 if len(comp) else 0, bool)
    has_own[comp[own]] = True
    return has_own[comp]


def cutter_penetration(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, radius: float,
                       spheres: TriangleSpheres, position_label: np.ndarray | None = None,
                       face_label: np.ndarray | None = None, adjacency: np.ndarray | None = None,
                       connect: float = 1.5) -> Penetration:
    """How deep the model (the triangles of ``spheres``) enters each flat-ended cutter cylinder
    (``tip (t,3)``, unit ``axis (t,3)``, ``length (t,)``, ``radius``): ``radius −``
    :func:`axis_distance_in_slab` maximised over every triangle near the cutter, clipped at 0.

    With ``position_label (t,)`` and ``face_label (m,)`` (e.g. patch ids) the depth is split into the
    position's own triangles (equal labels) and the others; with ``adjacency`` (``face_adjacency``) the
    others are split again into those joined to the own triangles within ``connect · radius`` of the
    axis (:func:`joined_to_own`: the patch's surroundings) and the remote ones; without, all others are
    remote."""
    tip, axis, length = np.asarray(tip, float), np.asarray(axis, float), np.asarray(length, float)
    t = len(tip)
    if not t:
        return clear_penetration(0)
    reach = radius * (connect if adjacency is not None else 1.0)
    si, fi = spheres.near_segments(tip, tip + length[:, None] * axis, reach)
    d = pair_distances(tip, axis, length, spheres, si, fi)
    keep = d <= reach
    si, fi, d = si[keep], fi[keep], d[keep]
    pen = np.maximum(radius - d, 0.0)
    own = (np.zeros(len(si), bool) if position_label is None or face_label is None
           else np.asarray(face_label)[fi] == np.asarray(position_label)[si])
    near = (joined_to_own(si, fi, own, np.asarray(adjacency), len(spheres.T)) & ~own if adjacency is not None
            else np.zeros(len(si), bool))
    out = [np.zeros(t) for _ in range(4)]
    for arr, sel in zip(out, (np.ones(len(si), bool), own, near, ~own & ~near)):
        np.maximum.at(arr, si[sel], pen[sel])
    # deepest triangle per position (the first pair among equals: deterministic)
    face = np.full(t, -1, dtype=np.int64)
    o = np.lexsort((-pen, si))
    first = np.r_[True, si[o][1:] != si[o][:-1]] if len(o) else np.zeros(0, bool)
    top = o[first]
    hit = pen[top] > 0
    face[si[top][hit]] = fi[top][hit]
    return Penetration(depth=out[0], face=face, depth_own=out[1], depth_near=out[2], depth_remote=out[3])


class Lift(NamedTuple):
    """Per cutter position, after :func:`lifted_positions`: ``lift`` (how far the tip was moved along the
    tool-side normal; 0 for a position clear as it is or not cleared), ``depth`` (how deep the model
    enters the cutter there; the unlifted depth where not cleared) and ``clear`` (``depth <= tol`` with ``lift <= max_lift``: the position can be cut there)."""

    lift: np.ndarray
    depth: np.ndarray
    clear: np.ndarray


def lifted_positions(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, normal: np.ndarray, radius: float,
                     spheres: TriangleSpheres, depth: np.ndarray, tol: float, max_lift: float,
                     steps: int = 4) -> Lift:
    """Colliding cutter positions moved off the surface along the unit tool-side ``normal (t,3)`` until
    the model no longer enters them: for the positions with ``depth (t,)`` (:func:`cutter_penetration`)
    above ``tol``,

        lift_{k+1} = lift_k + depth(tip + lift_k · normal),   lift_0 = 0,

    at most ``steps`` times (a plane in front of the cutter is cleared in one step: the depth falls by
    exactly the lift), each time against the whole model, stopping a position once it is clear
    (depth <= ``tol``) or its lift exceeds ``max_lift``.  A lifted position mills a surface ``lift``
    off the fitted one, away from the model: it leaves at most ``lift`` of material and never enters
    the model deeper than ``tol``.  Returns :class:`Lift` (axis and length unchanged)."""
    nominal = np.asarray(depth, float)
    depth = nominal.copy()
    lift = np.zeros(len(depth))
    active = np.flatnonzero(depth > tol) if max_lift > 0 else np.zeros(0, np.int64)
    for _ in range(steps):  # a handful of vectorised passes over the shrinking active set
        step = lift[active] + depth[active]
        active = active[step <= max_lift]
        if not len(active):
            break
        lift[active] += depth[active]
        depth[active] = cutter_penetration(tip[active] + lift[active, None] * normal[active], axis[active],
                                           length[active], radius, spheres).depth
        active = active[depth[active] > tol]
    clear = (depth <= tol) & (lift <= max_lift)
    return Lift(lift=np.where(clear, lift, 0.0), depth=np.where(clear, depth, nominal), clear=clear)


def span_samples(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, first: np.ndarray, step: float,
                 least: int = 15, most: int = 255) -> np.ndarray:
    """How many interior points to check on each move ``first[k] -> first[k] + 1`` so that no point of
    the cutter moves more than ``step`` from one to the next: a cutter point moves by at most
    ``|Δtip| + |Δaxis| · length`` over a move; rounded up to ``2^j − 1`` (the coarser points are among
    the finer ones) and clipped to [least, most].  ``(len(first),)``."""
    sweep = (np.linalg.norm(tip[first + 1] - tip[first], axis=1)
             + np.linalg.norm(axis[first + 1] - axis[first], axis=1) * np.maximum(length[first], length[first + 1]))
    need = np.clip(np.ceil(sweep / step) - 1, least, most)
    return np.minimum(2 ** np.ceil(np.log2(need + 1)).astype(np.int64) - 1, most)


def span_penetration(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, radius: float,
                     spheres: TriangleSpheres, first: np.ndarray, samples: int | None = None,
                     step: float | None = None) -> np.ndarray:
    """How deep the model enters the cutter along the straight move from position ``first[k]`` to
    ``first[k] + 1``: the largest :func:`cutter_penetration` over ``samples`` interior points (or, with
    ``step``, :func:`span_samples` per move; 15 without either), tip, axis (renormalised) and length interpolated
    linearly as a machine interpolates between two positions.  ``(len(first),)``."""
    first = np.asarray(first, np.int64)
    if not len(first):
        return np.zeros(0)
    if samples is None and step is not None:     # one call per sample count (a few powers of two)
        counts = span_samples(tip, axis, length, first, step)
        out = np.zeros(len(first))
        for n in np.unique(counts):
            out[counts == n] = span_penetration(tip, axis, length, radius, spheres, first[counts == n], int(n))
        return out
    samples = 15 if samples is None else samples
    s = (np.arange(1, samples + 1) / (samples + 1))[None, :, None]
    t0, t1 = tip[first][:, None], tip[first + 1][:, None]
    a = (1 - s) * axis[first][:, None] + s * axis[first + 1][:, None]
    a = a / np.maximum(np.linalg.norm(a, axis=2, keepdims=True), 1e-300)
    L = (1 - s[..., 0]) * length[first][:, None] + s[..., 0] * length[first + 1][:, None]
    d = cutter_penetration(((1 - s) * t0 + s * t1).reshape(-1, 3), a.reshape(-1, 3), L.ravel(), radius, spheres).depth
    return d.reshape(len(first), samples).max(axis=1)


def lifted_spans(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, normal: np.ndarray, radius: float,
                 spheres: TriangleSpheres, lift: Lift, joined: np.ndarray, nominal: np.ndarray, tol: float,
                 max_lift: float, rounds: int = 3, step: float | None = None) -> tuple[Lift, np.ndarray]:
    """The moves between consecutive positions cleared too: for every span ``k -> k+1`` with
    ``joined[k]`` (same patch) between two clear positions of ``lift`` (:func:`lifted_positions`) whose
    interior the model enters by ``d > tol`` (:func:`span_penetration` at the lifted tips, 15 points per
    move; with ``step``, the moves past 0.9 ``tol`` again at points ``step`` of cutter travel apart), both ends
    are lifted ``d`` further and re-checked against the whole model, at most ``rounds`` times; an end
    whose lift would exceed ``max_lift`` is no longer clear (its depth then the unlifted ``nominal``,
    as :func:`lifted_positions` reports it).  Returns ``(lift, span_clear (t−1,))``:
    ``span_clear[k]`` when both ends are clear and the move between them is within ``tol``."""
    lf, depth, clear = lift.lift.copy(), lift.depth.copy(), lift.clear.copy()
    joined = np.asarray(joined, bool)
    span_ok = np.zeros(len(joined), bool)
    for r in range(rounds + 1):
        cand = np.flatnonzero(joined & clear[:-1] & clear[1:])
        moved = tip + lf[:, None] * normal
        d = span_penetration(moved, axis, length, radius, spheres, cand)
        if step is not None:       # the moves within 10 % of the tolerance, again at the finer step
            near = np.flatnonzero(d > 0.9 * tol)
            d[near] = span_penetration(moved, axis, length, radius, spheres, cand[near], step=step)
        span_ok[:] = False
        span_ok[cand[d <= tol]] = True
        bad, dbad = cand[d > tol], d[d > tol]
        if not len(bad) or r == rounds:
            break
        extra = np.zeros(len(lf))
        np.maximum.at(extra, bad, dbad)
        np.maximum.at(extra, bad + 1, dbad)
        moved = np.flatnonzero(extra > 0)
        over = moved[lf[moved] + extra[moved] > max_lift]
        clear[over] = False
        moved = moved[lf[moved] + extra[moved] <= max_lift]
        lf[moved] += extra[moved]
        depth[moved] = cutter_penetration(tip[moved] + lf[moved, None] * normal[moved], axis[moved], length[moved],
                                          radius, spheres).depth
        clear[moved] = depth[moved] <= tol
    span_ok &= clear[:-1] & clear[1:]
    return Lift(lift=np.where(clear, lf, 0.0), depth=np.where(clear, depth, nominal), clear=clear), span_ok
