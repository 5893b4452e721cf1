"""Patches that touch, and the boundary curves they must share so OCC sews them into one shell.

Two patches are neighbours when the strips artifact says so through its points: a rail of one runs
through the same ruling end points as a rail of the other (the same keys of
:func:`~pipeline.fabrication.ruled_surface.end_point_keys`, in sequence — the whole rail, in either
direction, or part of it), or a boundary ruling of one is a boundary ruling of the other (the same two
end keys).  :func:`patch_links` finds both; :func:`patch_groups` joins the patches into the groups
that sewing should turn into one shell each.

Sewing at 0.01 mm needs the two faces to carry the same curve along their common boundary
(NOTES: "A rail shared by two patches must be the same curve, or sewing leaves micrometre gaps"):

* a common boundary ruling is the straight edge between the same two (snapped) points in both faces
  (the fit sets the end poles to them exactly);
* a rail shared whole is interpolated by both patches at ONE parameter list and degree
  (:func:`shared_rail_parameters`), and :func:`share_rail_poles` then copies the first patch's poles
  into the other (reversed when the rail runs the other way), so both faces hold one curve;
* a rail shared in part (one patch's rail is longer, or they overlap at an end), or a group whose
  links ask for two different parameter lists: the group gets linear rails, whose polyline through the
  common points is the same curve whatever each patch's parameters.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np

from pipeline.fabrication.ruled_surface import PatchRails, RuledPatch


class PatchLinks(NamedTuple):
    """Neighbouring patches (indices into the list given to :func:`patch_links`).

    ``rails (l, 4)``: patch i, its side (0 rail A, 1 rail B), patch j, its side, with i < j;
    ``whole (l,)``: the two rails have the same key sequence (``flipped``: one runs backwards);
    ``rulings (r, 2)``: patches i < j sharing a boundary ruling."""

    rails: np.ndarray
    whole: np.ndarray
    flipped: np.ndarray
    rulings: np.ndarray


def rail_segments(keys: tuple) -> np.ndarray:
    """The rail's segments between distinct consecutive keys as unordered key pairs ``(s, 2)``."""
    k = np.asarray(keys, np.int64)
    seg = np.stack([k[:-1], k[1:]], axis=1)
    seg = seg[seg[:, 0] != seg[:, 1]]
    return np.sort(seg, axis=1)


def pairs_sharing_a_row(owner: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Unique pairs ``(a, b)``, ``a < b``, of distinct owners holding an equal row of ``rows (n, 2)``."""
    if not len(rows):
        return np.zeros((0, 2), np.int64)
    _, inv = np.unique(rows, axis=0, return_inverse=True)
    inv = inv.ravel()
    o = np.lexsort((owner, inv))
    inv, owner = inv[o], owner[o]
    start = np.flatnonzero(np.r_[True, inv[1:] != inv[:-1]])
    size = np.diff(np.r_[start, len(inv)])
    out = [np.stack(np.meshgrid(owner[s:s + n], owner[s:s + n], indexing="ij"), -1).reshape(-1, 2)
           for s, n in zip(start[size > 1], size[size > 1])]        # groups are tiny (2-3 rails)
    if not out:
        return np.zeros((0, 2), np.int64)
    p = np.concatenate(out)
    p = p[p[:, 0] < p[:, 1]]
    return np.unique(p, axis=0)


def patch_links(patches: list[PatchRails]) -> PatchLinks:
    """The rails and boundary rulings the ``patches`` share (see the module docstring)."""
    rails = [(i, s, tuple(int(x) for x in p.keys[s])) for i, p in enumerate(patches) for s in (0, 1)]
    seg = [rail_segments(k) for _, _, k in rails]
    owner = np.repeat(np.arange(len(rails)), [len(x) for x in seg])
    rr = pairs_sharing_a_row(owner, np.concatenate(seg) if seg else np.zeros((0, 2), np.int64))
    rr = rr[np.array([rails[a][0] != rails[b][0] for a, b in rr], bool)] if len(rr) else rr
    whole = np.array([rails[a][2] in (rails[b][2], rails[b][2][::-1]) for a, b in rr], bool)
    flipped = np.array([rails[a][2] != rails[b][2] for a, b in rr], bool) & whole
    quad = np.array([[rails[a][0], rails[a][1], rails[b][0], rails[b][1]] for a, b in rr], np.int64).reshape(-1, 4)
    ends = np.array([[p.keys[0][e], p.keys[1][e]] for p in patches for e in (0, -1)], np.int64).reshape(-1, 2)
    ends = np.sort(ends, axis=1)
    owner = np.repeat(np.arange(len(patches)), 2)
    ok = ends[:, 0] != ends[:, 1]
    rulings = pairs_sharing_a_row(owner[ok], ends[ok])
    return PatchLinks(rails=quad, whole=whole, flipped=flipped, rulings=rulings)


def patch_groups(n: int, links: PatchLinks) -> np.ndarray:
    """Connected groups of ``n`` patches over all links: a label per patch (0, 1, ... in order of
    the lowest patch of each group) — the shells sewing should give."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([links.rails[:, [0, 2]], links.rulings]).reshape(-1, 2)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, label = connected_components(g, directed=False)
    _, first = np.unique(label, return_index=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    return rank[label]


def shared_rail_parameters(params: list, degrees: list, links: PatchLinks):
    """One parameter list and degree for every group of patches linked by whole shared rails:
    breadth-first over those links each patch takes its neighbour's list (as ``1 − u[::-1]`` when the
    rail runs the other way) and the group its lowest degree.  A group with a rail shared only in part
    or a link asking for a list other than the one already given (a conflict: a cycle, two neighbours)
    gets linear rails.  Returns ``(params, degrees, conflicts)``."""
    n = len(params)
    out_u = [np.asarray(u, float) for u in params]
    out_d = list(degrees)
    nb = [[] for _ in range(n)]
    for (i, _, j, _), whole, flip in zip(links.rails, links.whole, links.flipped):
        nb[i].append((int(j), bool(whole), bool(flip)))
        nb[j].append((int(i), bool(whole), bool(flip)))
    seen = np.zeros(n, bool)
    conflicts = 0
    for root in range(n):
        if seen[root] or not nb[root]:
            continue
        seen[root] = True
        group, queue, linear = [root], deque([root]), False
        while queue:
            i = queue.popleft()
            for j, whole, flip in nb[i]:
                linear |= not whole
                if not whole:
                    if not seen[j]:
                        seen[j] = True
                        group.append(j)
                        queue.append(j)
                    continue
                u = 1.0 - out_u[i][::-1] if flip else out_u[i]
                if not seen[j]:
                    seen[j] = True
                    out_u[j] = u.copy()
                    group.append(j)
                    queue.append(j)
                elif not np.allclose(out_u[j], u, rtol=0, atol=1e-12):
                    conflicts += 1
                    linear = True
        low = 1 if linear else min(out_d[i] for i in group)
        for i in group:
            out_d[i] = low
    return out_u, out_d, conflicts // 2


def reversed_curve(t: np.ndarray, poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Knots and poles of the same B-spline curve run backwards over ``[0, 1]``: ``(1 − t[::-1],
    poles[::-1])``."""
    return 1.0 - np.asarray(t)[::-1], np.asarray(poles)[::-1]


def share_rail_poles(surfaces: list[RuledPatch], links: PatchLinks) -> tuple[list[RuledPatch], int]:
    """The surfaces with every wholly shared rail made one curve: the second patch of each link takes
    the first one's poles (reversed when the rail runs the other way), if both have the same degree and
    (the reversed) knot vector up to 1e-12 — as :func:`shared_rail_parameters` arranges; linear rails
    through the same points are one curve already.  Returns ``(surfaces, rails made identical)``."""
    from dataclasses import replace

    out = list(surfaces)
    done = 0
    for (i, si, j, sj), whole, flip in zip(links.rails, links.whole, links.flipped):
        a, b = out[i], out[j]
        if not whole or a.degree != b.degree or len(a.t) != len(b.t):
            continue
        t, poles = (a.t, a.poles_a if si == 0 else a.poles_b)
        if flip:
            t, poles = reversed_curve(t, poles)
        if not np.allclose(t, b.t, rtol=0, atol=1e-12):
            continue
        out[j] = replace(b, t=np.array(t), **({"poles_a": poles.copy()} if sj == 0 else {"poles_b": poles.copy()}))
        done += 1
    return out, done
