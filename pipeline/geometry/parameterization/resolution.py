"""The edits that may still help a flattened piece that is over the stretch limit or overlapping after
the refinement of :mod:`pipeline.geometry.parameterization.refine` (its step 6, "resolution").

A piece of a developable net can stay bad for four reasons, each with its edit:

* it was re-flattened under the stricter boundary angle limit, or its glued edges keep the plane
  lengths of distorted neighbours: re-flatten it and its neighbours together without that limit
  (``("relax",)``, applied to a sub-state of the piece and its neighbours);

* a boundary vertex whose plane angle had to be clamped (its two boundary edges would cross in the
  plane, a slit tip at a saddle with no interior fan vertex to extend the cut to): split the piece
  through that vertex, between the first and the last face of its fan
  (:func:`clamped_tip_pairs`, the three most clamped), so each part gets less than 2π there;
* an uncut interior cone (|angle defect| above ``cone_tolerance``, below the stage's
  ``cut_cones_above``): a shortest cut from it to the boundary (:func:`cone_vertices`);
* anything else: split the piece in two between its worst face and the face farthest from it
  (:func:`worst_far_pair`).

:func:`resolution_edits` lists them in that order, the splits with a smallest part of
``min_faces``, then a quarter of that, then one face; :func:`apply_edit` makes one. The driver
(:func:`pipeline.geometry.parameterization.refine.resolve`) keeps the edit that lowers the largest
stretch most, so the largest stretch of the net never rises.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse.csgraph as csgraph

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.parameterization.flatstate import CutState
from pipeline.geometry.parameterization.netedits import (overlap_seeds, paths_to_boundary, split_by_labels,
                                                         split_edges, split_parts)
from pipeline.geometry.parameterization.splitting import SplitRule, dual_graph

__all__ = ["Edit", "clamped_tip_pairs", "cone_vertices", "worst_far_pair", "split_sizes", "resolution_edits",
           "apply_edit"]

Edit = tuple
"""``("relax",)``, ``("split", (face a, face b), min_faces)`` or ``("cut", vertex)``."""


def piece_boundary(lay, p) -> np.ndarray:
    """(b, 2) directed boundary edges of piece ``p`` in loop order (the piece on the left)."""
    return lay.bedges[lay.offsets[p]:lay.offsets[p + 1]]


def clamped_tip_pairs(state: CutState, lay, p) -> list:
    """For every boundary vertex ``v`` of piece ``p`` whose boundary angle was clamped (or that is under
    the stricter angle limit): the pair (face with the boundary edge v→next, face with prev→v), the two
    ends of v's fan. A split between them runs through v. Most clamped first."""
    be = piece_boundary(lay, p)
    a = be[:, 0]
    prev = np.roll(a, 1)
    strict = state.strict_in[state.origin[a]]
    bad = np.flatnonzero(state.clamped[a] | strict)
    if len(bad) == 0:
        return []
    faces = np.flatnonzero(lay.piece == p)
    Fp = state.F[faces]
    # directed edge (i, j) of a face -> that face, for the piece's faces
    n = len(state.origin)
    keys = np.concatenate([Fp[:, 0] * n + Fp[:, 1], Fp[:, 1] * n + Fp[:, 2], Fp[:, 2] * n + Fp[:, 0]])
    owner = np.tile(faces, 3)
    order = np.argsort(keys)
    keys, owner = keys[order], owner[order]

    def face_of(i, j):
        k = np.searchsorted(keys, i * n + j)
        return int(owner[k]) if k < len(keys) and keys[k] == i * n + j else -1

    depth = state.k_raw[a[bad]] - state.k_target[a[bad]]
    pairs = []
    for i in bad[np.argsort(depth)].tolist():     # a handful of vertices per piece
        f0, f1 = face_of(a[i], be[i, 1]), face_of(prev[i], a[i])
        if f0 >= 0 and f1 >= 0 and f0 != f1:
            pairs.append((f0, f1))
    return pairs


def cone_vertices(state: CutState, lay, p, tolerance: float, count: int = 5) -> list:
    """Interior vertices of piece ``p`` with |angle defect| > ``tolerance``, largest first (at most ``count``)."""
    bm = np.zeros(len(state.origin), dtype=bool)
    bm[lay.bedges[:, 0]] = True
    verts = np.unique(state.F[lay.piece == p])
    verts = verts[~bm[verts]]
    if len(verts) == 0:
        return []
    K = np.abs(angle_defect(state.V, state.F, boundary_mask=bm))[verts]
    keep = K > tolerance
    return verts[keep][np.argsort(-K[keep], kind="stable")][:count].tolist()


def worst_far_pair(state: CutState, lay, p) -> tuple[int, int]:
    """(worst face, farthest face from it over the piece's dual graph) of piece ``p``; the worst face is
    the most stretched one."""
    faces = np.flatnonzero(lay.piece == p)
    i = int(np.argmax(state.stretch[faces]))
    D = csgraph.dijkstra(dual_graph(state.V, state.F, faces), directed=False, indices=[i])[0]
    return int(faces[i]), int(faces[int(np.argmax(np.where(np.isfinite(D), D, -1)))])


def split_sizes(min_faces: int) -> list:
    """``min_faces``, a quarter of it and 1 (distinct, decreasing): the smallest parts a resolving
    split may leave."""
    m = max(int(min_faces), 1)
    return sorted({m, max(m // 4, 1), 1}, reverse=True)


def resolution_edits(state: CutState, lay, p, min_faces: int, cone_tolerance: float, overlap=None) -> list:
    """The edits to try on piece ``p``, most promising first (see the module docstring); ``overlap``:
    its :func:`~pipeline.geometry.parameterization.overlap.piece_overlap` result when it overlaps (its
    witness pairs are split first)."""
    seeds = []
    if overlap is not None:
        seeds, _ = overlap_seeds(state.V, state.F, state.uv, np.flatnonzero(lay.piece == p), overlap)
    tips = clamped_tip_pairs(state, lay, p)
    edits = [("relax",)] + [("split", pair, m) for pair in seeds[:2] + tips[:3] for m in split_sizes(min_faces)]
    edits += [("cut", v) for v in cone_vertices(state, lay, p, cone_tolerance)]
    edits += [("split", worst_far_pair(state, lay, p), m) for m in split_sizes(min_faces)]
    return edits


def apply_edit(state: CutState, lay, p, edit: Edit, rule: SplitRule | None = None) -> bool:
    """Make ``edit`` on piece ``p`` of ``state`` (current layout ``lay``; a split by ``rule``, see
    :func:`~pipeline.geometry.parameterization.netedits.split_parts`); the stricter boundary angle
    limit of the piece is lifted (its parts are flattened afresh). Returns whether the cut changed."""
    mask = lay.piece == p
    if edit[0] == "relax":          # re-flatten every piece here together, without the stricter limit
        state.relax_strict(np.arange(len(state.F)))
        return True
    if edit[0] == "cut":
        bm = np.zeros(len(state.origin), dtype=bool)
        bm[lay.bedges[:, 0]] = True
        path = paths_to_boundary(state.V, state.F, bm, [edit[1]], mask)
        if not path:
            return False
        split_edges(state, path)
    else:
        (s0, s1), m = edit[1], edit[2]
        label = lay.piece.copy()
        if split_parts(state, lay, label, p, [(s0, s1)], m, lay.n_pieces, rule=rule) == lay.n_pieces:
            return False
        split_by_labels(state, label)
    state.relax_strict(np.flatnonzero(mask))
    return True
