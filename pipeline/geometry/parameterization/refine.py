"""Flattening and refining a cut net (thesis §7.3.3): the driver of the flatten stage.

The net is a :class:`~pipeline.geometry.parameterization.flatstate.CutState` (disk pieces, flattened
by BFF (:func:`pipeline.geometry.parameterization.bff.bff_flatten`: zero boundary scale factors, least
area distortion of all conformal maps, exact boundary, one shared length per glued edge pair) or by
LSCM as a baseline). The first flattening solves all pieces jointly. Every later change of the cut
re-flattens only the pieces it changed: their glued edges to unchanged pieces keep those partners'
plane lengths in the closure projection, so glued pairs still match exactly and the unchanged pieces
keep their UVs; a changed piece left with too little free perimeter takes its neighbours in. Local
work (slit tips, stretch refinement) runs on a sub-state of the changed pieces and their neighbours
that is spliced back. The changes (:mod:`pipeline.geometry.parameterization.netedits`), in this order,
with the :class:`RefineSettings` that drive them:

0. *Strong cones* (``cut_cones_above``): interior vertices the cut left with a large angle defect are
   joined to the boundary by a shortest extra cut (a conformal map concentrates the whole defect there).
1. *Crack gluing* (``reglue_cracks``): where the two copies of a cut edge meet at a slit tip whose 3-D
   angle sum is within ``crack_angle_tolerance`` (rad) of 2π and their far ends land within
   ``crack_tolerance`` × edge length of each other in the plane, the copies are welded (zipping the
   slit from its tip while that holds) and re-flattened; up to five rounds (§7.3.3, Figure 7.16 bottom).
2. *Crossing slit tips* (BFF only): a boundary vertex whose plane angle π − k̃ exceeds 360° by more
   than ``extend_tips_above_deg`` (a slit tip at a saddle: its two edges would cross) is cut through
   along the fan edge that halves its angle; target curvatures still below π − ``max_boundary_angle_deg``
   afterwards (no interior fan vertex to cut to) are raised to it and the difference is taken from loop
   neighbours (:func:`pipeline.geometry.parameterization.bff.clamp_turning`). Steps 0 and 2 follow
   every later change (:func:`settle`).
3. *Small pieces* (``min_piece_faces``): a piece under this size is welded to the neighbour it shares
   the most glued edges with, when the union is still a disk.
4. *Overlaps* (``remove_overlaps``, :func:`remove_overlaps`): a piece whose outline covers some area
   twice (winding numbers of the noded outline, shapely) or has flipped triangles is split in two along
   an extra cut between two faces that land on top of each other and re-flattened. The cut
   (``split_method``, :mod:`pipeline.geometry.parameterization.splitting`) is by default a minimum cut
   between the two faces' sides near their geodesic Voronoi boundary (``split_band``), where crossing
   an edge costs its length times ``split_crease_cost`` along creases (|dihedral| above
   ``split_crease_deg``) and welded seams of the cut stage, 1 elsewhere — short cuts that follow creases
   — with level sets of the difference of dual-graph distances from the two faces as the fallback;
   both parts disks of at least ``min_piece_faces`` faces. The splits of steps 5 and 6 cut the same
   way. A piece too small to split is first welded to a neighbour and the union split anew (once per
   piece: a piece mostly welded before is not welded again), else re-flattened with the stricter
   ``stuck_boundary_angle_deg`` (a clamp of its boundary angles distorts it and, through its glued
   lengths, its neighbours, so it comes last). Until every piece is overlap-free or ``max_splits``
   changes were made.
5. *Stretch* (``stretch_limit``, :func:`stretch_step`): while the worst piece's largest isometric
   stretch max(σ₁, 1/σ₂) exceeds the limit, a shortest cut is made from the interior vertex of worst
   distortion next to its worst triangle to its boundary (an uncut cone's defect spreads as the
   conformal factor e^u around it; the cut brings u back to 0 there), or, without such a vertex, the
   piece is split in two; then steps 2 and 4 on that piece. The change is kept only when the largest
   stretch of the re-flattened pieces drops and they stay overlap-free (so the overall maximum never
   rises); otherwise it is undone and the next candidate vertex tried. At most ``max_stretch_cuts``
   kept changes. Nothing is clamped: the metric is that of the UVs written out.

Then, in :func:`flatten_net`, step 6 (*resolution*, :func:`resolve`), step 7 (*joins*,
:func:`join_pieces`) and step 8 (*outline fairing*, ``fair_outlines``,
:mod:`pipeline.geometry.parameterization.fairing`): teeth of zigzag seams — a corner fan of one to
``fair_max_fan`` faces jutting out of a piece — are handed to the piece on the other side where that
lowers the summed outline turn (a nearly flat two-face fan may first be re-triangulated by an edge
flip, ``fair_flip_max_deg``), then ``fair_relax_sweeps`` sweeps move every other seam vertex half way
to its seam neighbours' midpoint along the surface; both kept only where the pieces they touch
re-flatten overlap-free within ``stretch_limit`` and nothing becomes a cone.

:func:`flatten_net` runs steps 0–8 and returns the counts of what was done (:data:`COUNTS`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.errors import StageResultError
from pipeline.geometry.parameterization import fairing, netedits
from pipeline.geometry.parameterization.flatstate import CutState
from pipeline.geometry.parameterization.overlap import piece_overlap
from pipeline.geometry.parameterization.pieces import piece_layout
from pipeline.geometry.parameterization.resolution import apply_edit, resolution_edits
from pipeline.geometry.parameterization.splitting import SplitRule

__all__ = ["RefineSettings", "split_rule", "COUNTS", "UnresolvedPiece", "cut_state", "local_state", "settle",
           "remove_overlaps", "stretch_step", "refine", "piece_in_sub_state", "bad_piece", "resolve_step",
           "shatter_piece", "resolve", "join_step", "join_pieces", "flatten_net"]

COUNTS = ("splits", "cracks", "merged", "cones", "tips", "strict", "stretch", "resolved", "shattered", "joined",
          "faired", "relaxed")
"""Keys of the counts :func:`flatten_net` returns: overlap splits, crack welds, pieces merged, cones
cut, slit tips extended, strict re-flattening rounds, stretch changes kept, resolution edits kept,
faces of pieces split into single triangles (the last resort of the resolution step), pairs of
pieces joined by step 7, corner fans moved across a seam and seam vertex moves kept by step 8."""

RELAX_MAX_FOLD_DEG = 45.0
"""Step 8 relaxes a seam vertex only when its star's faces differ in direction by at most this."""

CONE_TOLERANCE = 1e-3
"""|angle defect| (rad) above which an interior vertex counts as a cone in the resolution step (the
cut stage's default epsilon)."""


@dataclass(frozen=True)
class RefineSettings:
    """What the refinement of a cut net does (the flatten stage's settings of the same names; see the
    module docstring for the step each one drives).

    ``method`` ``"bff"`` or ``"lscm"``; ``max_boundary_angle_deg`` None: pure BFF (no clamp, no tip
    extension); ``cut_cones_above`` and ``stretch_limit`` None: that step is off. ``fair_outlines``
    (step 8) is off unless asked for; ``fair_max_deviation`` is relative to the bounding-box diagonal.
    """

    method: str
    remove_overlaps: bool
    max_splits: int
    overlap_tolerance: float
    min_piece_faces: int
    reglue_cracks: bool
    crack_tolerance: float
    cut_cones_above: float | None
    max_boundary_angle_deg: float | None
    extend_tips_above_deg: float
    tip_extensions: int
    stuck_boundary_angle_deg: float
    crack_angle_tolerance: float
    stretch_limit: float | None
    max_stretch_cuts: int
    resolve: bool = True
    join_pieces: bool = True
    join_max_fold_deg: float | None = None
    fair_outlines: bool = False
    fair_max_fold_deg: float = 20.0
    fair_max_fan: int = 3
    fair_flip_max_deg: float = 5.0
    fair_relax_sweeps: int = 12
    fair_max_deviation: float = 5e-4
    split_method: str = "mincut"
    split_crease_deg: float = 20.0
    split_crease_cost: float = 0.1
    split_band: float = 0.5


def split_rule(settings: RefineSettings) -> SplitRule:
    """How the splits of steps 4–6 choose their cut (:class:`~pipeline.geometry.parameterization.splitting.SplitRule`
    from the ``split_*`` settings)."""
    return SplitRule(method=settings.split_method, crease_deg=settings.split_crease_deg,
                     crease_cost=settings.split_crease_cost, band=settings.split_band)


class UnresolvedPiece(StageResultError):
    """A piece the resolution step could not bring within the stretch limit or free of overlap."""


class _NoBar:
    """A progress bar that shows nothing (trials on a sub-state report no progress)."""

    def set_description(self, *_):
        pass

    def update(self, *_):
        pass


def cut_state(V, F, source, seam, settings: RefineSettings) -> CutState:
    """The unflattened :class:`CutState` of a cut mesh ``(V, F)`` with ``source`` (n,) the uncut vertex
    each vertex copies and ``seam`` (n,) seam flags (or None). Raises ValueError unless every piece is
    a topological disk (one boundary loop)."""
    piece_layout(F, len(V), source)
    return CutState(V, F, source, seam, method=settings.method, max_angle_deg=settings.max_boundary_angle_deg,
                    stuck_angle_deg=settings.stuck_boundary_angle_deg)


def local_state(state: CutState, clamp: bool = True) -> CutState:
    """The part of the state the next solve touches: a sub-state of the pending pieces and their
    neighbours (so a piece whose fixed glued lengths leave too little freedom can take them in), or
    the state itself when that is most of it."""
    pending = state.pending(clamp)
    region = state.neighbours(pending)[state.layout.piece]
    if region.sum() > 0.5 * len(region):
        return state
    return state.extract(region)


def settle(state: CutState, settings: RefineSettings, counts: dict):
    """After a change of the cut: cut strong cones, flatten what changed, cut through crossing slit
    tips (steps 0 and 2) — on a sub-state of the changed pieces, spliced back. Returns the layout."""
    local = local_state(state)
    if settings.cut_cones_above is not None:
        counts["cones"] += netedits.cut_cones(local, settings.cut_cones_above)
    local.solve()
    if settings.method == "bff" and settings.max_boundary_angle_deg is not None:
        lo = -np.pi - np.deg2rad(settings.extend_tips_above_deg)
        for _ in range(settings.tip_extensions):
            k = netedits.extend_tips(local, lo)
            if not k:
                break
            counts["tips"] += k
            local.solve()
    return state.splice(local) if local is not state else state.layout


def remove_overlaps(state: CutState, settings: RefineSettings, counts: dict, bar) -> int:
    """Step 4: split overlapping pieces (welding or re-flattening those too small to split) until every
    piece is overlap-free or the budget runs out. Returns the number of pieces left overlapping."""
    strict_ok = settings.method == "bff" and settings.max_boundary_angle_deg is not None
    stuck = 0
    while settings.remove_overlaps and counts["splits"] + counts["merged"] + counts["strict"] < settings.max_splits:
        k, stuck = netedits.split_overlapping(state, state.layout, settings.overlap_tolerance,
                                              settings.min_piece_faces, strict_ok, split_rule(settings))
        if not k:
            break
        if k == -2:   # no split possible: stricter boundary angles for the stuck pieces
            counts["strict"] += 1
        elif k < 0:   # no split possible: a small piece was welded to a neighbour instead
            counts["merged"] += 1
        else:
            counts["splits"] += k
        lay = settle(state, settings, counts)
        bar.set_description(f"flatten: {lay.n_pieces} pieces")
        bar.update()
    return stuck


def stretch_step(state: CutState, settings: RefineSettings, counts: dict, tried: set, skip) -> bool:
    """Step 5 once: a stretch refinement (:func:`pipeline.geometry.parameterization.netedits.cut_stretch`)
    of the worst piece, on a sub-state of it and its neighbours, followed by overlap removal there;
    spliced back only when the sub-state's largest stretch drops and its re-flattened pieces are
    overlap-free. ``tried`` collects the vertices cut from, ``skip`` (m,) the faces of pieces given up
    on. Returns False when no piece above the limit is left to try."""
    lay = state.layout
    worst = np.full(lay.n_pieces, -1.0)
    np.maximum.at(worst, lay.piece[~skip], state.stretch[~skip])
    p = int(np.argmax(worst))
    if worst[p] <= settings.stretch_limit:
        return False
    target = lay.piece == p
    single = np.zeros(lay.n_pieces, dtype=bool)
    single[p] = True
    region = state.neighbours(single)[lay.piece]
    sub = state.extract(region)
    sub_skip = ~target[region]
    step = netedits.cut_stretch(sub, sub.layout, settings.stretch_limit, settings.min_piece_faces, tried, sub_skip,
                                split_rule(settings))
    if step is None:
        skip |= target
        return True
    _, kind = step
    trial = dict(counts)
    settle(sub, settings, trial)
    remove_overlaps(sub, settings, trial, _NoBar())     # a cut slit at a saddle may overlap: split it
    ok = sub.stretch.max() < state.stretch[region].max() - 1e-9
    slay = sub.layout
    for q in np.unique(slay.piece[sub.touched]).tolist() if ok else []:
        sel = slay.piece == q
        ov = piece_overlap(sub.uv, sub.F[sel], slay.loops[q])
        if ov["overlap_area"] > settings.overlap_tolerance * ov["area"] or len(ov["flipped"]):
            ok = False
            break
    if ok:
        state.splice(sub)
        counts.update(trial)
        counts["stretch"] += 1
        return True
    state.solved_faces += sub.solved_faces      # the work of a change that was undone still counts
    if kind == "split":
        skip |= target
    return True


def refine(state: CutState, settings: RefineSettings, counts: dict, bar) -> int:
    """Steps 4 and 5: overlap removal, then stretch refinement of the worst piece while it helps (each
    kept change lowers the largest stretch of the pieces it touched and leaves them overlap-free, so
    the overall maximum never rises). Returns the number of pieces left overlapping."""
    stuck = remove_overlaps(state, settings, counts, bar)
    if settings.stretch_limit is None:
        return stuck
    tried: set = set()
    skip = np.zeros(len(state.F), dtype=bool)
    for _ in range(settings.max_stretch_cuts * 4):
        if counts["stretch"] >= settings.max_stretch_cuts or not stretch_step(state, settings, counts, tried, skip):
            break
        bar.update()
    return stuck


def piece_in_sub_state(lay, region, sub: CutState, p: int) -> int:
    """The id in ``sub`` (:meth:`CutState.extract` of the faces ``region`` of a state whose layout is
    ``lay``) of that state's piece ``p``: sub-states keep the faces in order, so the piece's first face
    is found among the region's."""
    first = int(np.flatnonzero(lay.piece == p)[0])
    return int(sub.layout.piece[int(np.searchsorted(np.flatnonzero(region), first))])


def bad_piece(state: CutState, settings: RefineSettings) -> tuple[int, str] | None:
    """The piece the resolution step works on next, with what is wrong with it: an overlapping piece
    (``"overlap"``; overlap area above ``overlap_tolerance`` of its area, or a flipped triangle; only
    with ``remove_overlaps``) first,
    else the piece of largest stretch when it exceeds ``stretch_limit`` (``"stretch"``); None when every
    piece is fine."""
    lay = state.layout
    over = netedits.overlapping_pieces(state, lay, settings.overlap_tolerance) if settings.remove_overlaps else []
    if over:
        return int(over[0][0]), "overlap"
    if settings.stretch_limit is None:
        return None
    worst = np.zeros(lay.n_pieces)
    # an undefined stretch (a triangle without area) is not within the limit: NaN > limit is False
    np.maximum.at(worst, lay.piece, np.where(np.isnan(state.stretch), np.inf, state.stretch))
    p = int(np.argmax(worst))
    return (p, "stretch") if worst[p] > settings.stretch_limit else None


def _overlap_free(sub: CutState, tol: float) -> bool:
    """Whether every piece of ``sub`` re-flattened since the last reset is overlap-free."""
    slay = sub.layout
    for q in np.unique(slay.piece[sub.touched]).tolist():
        ov = piece_overlap(sub.uv, sub.F[slay.piece == q], slay.loops[q])
        if ov["overlap_area"] > tol * ov["area"] or len(ov["flipped"]):
            return False
    return True


def resolve_step(state: CutState, settings: RefineSettings, counts: dict, p: int) -> bool:
    """Step 6 once, on piece ``p``: try the edits of
    :func:`pipeline.geometry.parameterization.resolution.resolution_edits` on a sub-state of the piece
    and its neighbours (each followed by steps 0, 2 and 4 there) and splice back the one whose
    re-flattened pieces are overlap-free with the lowest largest stretch, when that is below the
    region's (for an overlapping piece: any overlap-free result); the first within ``stretch_limit``
    ends the search. Returns False when no edit qualified."""
    lay = state.layout
    single = np.zeros(lay.n_pieces, dtype=bool)
    single[p] = True
    region = state.neighbours(single)[lay.piece]
    before = float(state.stretch[region].max())
    base = state.extract(region)
    tp = piece_in_sub_state(lay, region, base, p)
    blay = base.layout
    ov = piece_overlap(base.uv, base.F[blay.piece == tp], blay.loops[tp])
    bad = ov["overlap_area"] > settings.overlap_tolerance * ov["area"] or len(ov["flipped"])
    best = None
    for edit in resolution_edits(base, blay, tp, settings.min_piece_faces, CONE_TOLERANCE, ov if bad else None):
        sub = state.extract(region)
        if not apply_edit(sub, sub.layout, tp, edit, split_rule(settings)):
            continue
        trial = dict(counts)
        settle(sub, settings, trial)
        remove_overlaps(sub, settings, trial, _NoBar())
        state.solved_faces += sub.solved_faces
        if not _overlap_free(sub, settings.overlap_tolerance):
            continue
        worst = float(sub.stretch.max())
        if (worst < before - 1e-9 or bad) and (best is None or worst < best[0]):
            best = (worst, sub, trial)
        if settings.stretch_limit is not None and worst <= settings.stretch_limit:
            break
    if best is None:
        return False
    _, sub, trial = best
    state.solved_faces -= sub.solved_faces      # counted above, and again by the splice below
    state.splice(sub)
    counts.update(trial)
    counts["resolved"] += 1
    return True


def shatter_piece(state: CutState, p: int, counts: dict) -> bool:
    """Cut every interior edge of piece ``p``: each of its faces becomes a piece of its own. Returns
    False when it is a single triangle already."""
    lay = state.layout
    faces = np.flatnonzero(lay.piece == p)
    if len(faces) < 2:
        return False
    label = lay.piece.copy()
    label[faces] = lay.n_pieces + np.arange(len(faces))
    netedits.split_by_labels(state, label)
    counts["shattered"] += len(faces)
    return True


def resolve(state: CutState, settings: RefineSettings, counts: dict, bar) -> None:
    """Step 6: while a piece overlaps or exceeds ``stretch_limit``, :func:`resolve_step` on it; when no
    edit helps, the whole net is re-flattened without the stricter boundary angle limit (the local
    re-solves keep glued lengths of neighbours, whose distortion builds up) and the steps go on; when
    that does not help either, the piece is split into its triangles (:func:`shatter_piece`; a
    triangle flattened with the rest of the net keeps its 3-D lengths and angles, stretch 1) and the
    net re-flattened. Each such split adds pieces, so this ends. Raises :class:`UnresolvedPiece`,
    naming the piece, when one is left all the same."""
    relaxed = False
    for _ in range(len(state.F)):
        worst = bad_piece(state, settings)
        if worst is None:
            return
        if not resolve_step(state, settings, counts, worst[0]):
            if relaxed:
                if not shatter_piece(state, worst[0], counts):
                    break
            relaxed = True
            state.relax_strict(np.arange(len(state.F)))
            settle(state, settings, counts)
        bar.set_description(f"flatten: resolving, {state.layout.n_pieces} pieces")
        bar.update()
    worst = bad_piece(state, settings)
    if worst is None:
        return
    p, what = worst
    lay = state.layout
    faces = np.flatnonzero(lay.piece == p)
    centre = state.V[state.F[faces]].reshape(-1, 3).mean(axis=0)
    where = ", ".join(f"{c:.4g}" for c in centre)
    problem = ("still covers part of itself twice" if what == "overlap" else
               f"still stretches by {state.stretch[faces].max():.4f} > stretch_limit {settings.stretch_limit}")
    raise UnresolvedPiece(
        f"flatten: piece {p} ({len(faces)} faces, around ({where}) in model units) {problem} after "
        f"{counts['resolved']} resolution edits; raise flatten.stretch_limit, let the develop stage run "
        "longer so the surface is closer to developable there, or set flatten.resolve: false to keep such "
        "pieces (they are counted in the manifest)")


def _piece_keys(lay, sizes: np.ndarray) -> list[tuple[int, int]]:
    """(first face, face count ``sizes``) of every piece: faces keep their indices through every edit,
    so this names a piece until it changes."""
    first = np.full(lay.n_pieces, len(lay.piece), dtype=np.int64)
    np.minimum.at(first, lay.piece, np.arange(len(lay.piece)))
    return list(zip(first.tolist(), sizes.tolist()))


def join_step(state: CutState, settings: RefineSettings, counts: dict, failed: set) -> bool:
    """Step 7 once: weld the first pair of neighbouring pieces, smallest piece first, whose union is a
    disk that flattens overlap-free within ``stretch_limit`` and that fold by at most
    ``join_max_fold_deg`` along the edges they share (None: any fold) (flattened on a sub-state of the two and
    their neighbours, spliced back only then). ``failed`` collects the pairs tried in vain (by
    :func:`_piece_keys`, so a pair is tried again once either piece changed). Returns whether a pair
    was joined."""
    lay = state.layout
    sizes = np.bincount(lay.piece, minlength=lay.n_pieces)
    names = _piece_keys(lay, sizes)
    glued = lay.partner >= 0
    a, b = lay.bpiece[glued], lay.bpiece[lay.partner[glued]]
    lo, hi = np.minimum(a, b)[a != b], np.maximum(a, b)[a != b]
    pair_key = np.unique(lo * lay.n_pieces + hi)          # the pairs in (lo, hi) order, once each
    pairs = np.stack([pair_key // lay.n_pieces, pair_key % lay.n_pieces], axis=1)
    order = np.lexsort((np.maximum(sizes[pairs[:, 0]], sizes[pairs[:, 1]]),
                        np.minimum(sizes[pairs[:, 0]], sizes[pairs[:, 1]])))
    for p, q in pairs[order].tolist():
        key = (names[p], names[q])
        if key in failed:
            continue
        if settings.join_max_fold_deg is not None and \
                netedits.glued_fold_deg(state, lay, p, q) > settings.join_max_fold_deg:
            failed.add(key)
            continue
        single = np.zeros(lay.n_pieces, dtype=bool)
        single[[p, q]] = True
        region = state.neighbours(single)[lay.piece]
        sub = state.extract(region)
        sp_, sq_ = (piece_in_sub_state(lay, region, sub, r) for r in (p, q))
        if netedits.weld_between(sub, sub.layout, sp_, sq_):
            sub.solve()
            if sub.stretch.max() <= settings.stretch_limit and _overlap_free(sub, settings.overlap_tolerance):
                state.splice(sub)
                counts["joined"] += 1
                return True
        state.solved_faces += sub.solved_faces
        failed.add(key)
    return False


def join_pieces(state: CutState, settings: RefineSettings, counts: dict, bar) -> None:
    """Step 7: join neighbouring pieces while a union still flattens overlap-free within
    ``stretch_limit`` (:func:`join_step`), so the net has fewer, larger pieces and every guarantee of
    step 6 holds. Off without a stretch limit."""
    if settings.stretch_limit is None:
        return
    failed: set = set()
    for _ in range(state.layout.n_pieces):
        if not join_step(state, settings, counts, failed):
            return
        bar.set_description(f"flatten: joining, {state.layout.n_pieces} pieces")
        bar.update()


def flatten_net(state: CutState, settings: RefineSettings, bar=None) -> dict:
    """Steps 0–8 of the module docstring on the state, flattened at the end (``bar``: a progress bar
    with ``update()`` and ``set_description()``, or None). Returns the counts (:data:`COUNTS`)."""
    bar = _NoBar() if bar is None else bar
    counts = dict.fromkeys(COUNTS, 0)
    if settings.cut_cones_above is not None:
        counts["cones"] += netedits.cut_cones(state, settings.cut_cones_above)
    state.solve(clamp=False)
    bar.update()
    if settings.reglue_cracks and settings.crack_tolerance > 0:
        for _ in range(5):
            k = netedits.zip_cracks(state, settings.crack_tolerance, settings.crack_angle_tolerance)
            if not k:
                break
            counts["cracks"] += k
            state.solve(clamp=False)
            bar.update()
    lay = settle(state, settings, counts)
    for _ in range(100):
        k = netedits.merge_small(state, lay, settings.min_piece_faces)
        if not k:
            break
        counts["merged"] += k
        lay = settle(state, settings, counts)
        bar.update()
    refine(state, settings, counts, bar)
    if settings.resolve:
        resolve(state, settings, counts, bar)
    if settings.join_pieces:
        join_pieces(state, settings, counts, bar)
    if settings.fair_outlines:
        counts["faired"] += fairing.fair_outlines(state, settings.stretch_limit, settings.overlap_tolerance,
                                                  settings.crack_angle_tolerance, settings.fair_max_fold_deg,
                                                  settings.fair_max_fan, settings.min_piece_faces,
                                                  flip_max_deg=settings.fair_flip_max_deg)
        if settings.fair_relax_sweeps:
            V = state.V
            diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) if len(V) else 0.0
            counts["relaxed"] += fairing.fair_positions(state, settings.stretch_limit, settings.overlap_tolerance,
                                                        RELAX_MAX_FOLD_DEG, CONE_TOLERANCE,
                                                        settings.fair_max_deviation * diag,
                                                        sweeps=settings.fair_relax_sweeps)
        bar.update()
    return counts
