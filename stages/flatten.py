"""flatten: lay every disk piece of the cut mesh flat, overlap-free, with glued edges matching.

Method (config ``method``): Boundary First Flattening with zero boundary scale factors
(:func:`pipeline.geometry.parameterization.bff.bff_flatten`; least area distortion of all conformal maps, exact
boundary, one shared length per glued edge pair) or LSCM as a baseline. True lengths: UVs are in the
input's units times ``scale``; nothing is area-normalised.

The first flattening solves all pieces jointly. Every later change of the cut re-flattens only the
pieces it changed (:class:`pipeline.geometry.parameterization.flatstate.CutState`): their glued edges to unchanged
pieces keep those partners' plane lengths in the closure projection, so glued pairs still match
exactly and the unchanged pieces keep their UVs; a changed piece left with too little free perimeter
takes its neighbours in. Local work (slit tips, stretch refinement) runs on a sub-state of the changed
pieces and their neighbours that is spliced back. The changes (:mod:`pipeline.geometry.parameterization.netedits`), in
this order:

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
   neighbours (:func:`pipeline.geometry.parameterization.bff.clamp_turning`). Steps 0 and 2 follow every later change.
3. *Small pieces* (``min_piece_faces``): a piece under this size is welded to the neighbour it shares
   the most glued edges with, when the union is still a disk.
4. *Overlaps* (``remove_overlaps``): a piece whose outline covers some area twice (winding numbers of
   the noded outline, shapely) or has flipped triangles is split in two along an extra cut between two
   faces that land on top of each other (level sets of the difference of dual-graph distances from
   them, both parts disks of at least ``min_piece_faces`` faces) and re-flattened. A piece too small to
   split is first welded to a neighbour and the union split anew (once per piece: a piece mostly welded
   before is not welded again), else re-flattened with the stricter ``stuck_boundary_angle_deg`` (a
   clamp of its boundary angles distorts it and, through its glued lengths, its neighbours, so it comes
   last). Until every piece is overlap-free or ``max_splits`` changes were made (``unresolved_pieces``
   counts what is left).
5. *Stretch* (``stretch_limit``): while the worst piece's largest isometric stretch max(σ₁, 1/σ₂)
   exceeds the limit, a shortest cut is made from the interior vertex of worst distortion next to its
   worst triangle to its boundary (an uncut cone's defect spreads as the conformal factor e^u around
   it; the cut brings u back to 0 there), or, without such a vertex, the piece is split in two; then
   steps 2 and 4 on that piece. The change is kept only when the largest stretch of the re-flattened
   pieces drops and they stay overlap-free (so the overall maximum never rises); otherwise it is undone
   and the next candidate vertex tried. At most ``max_stretch_cuts`` kept changes;
   ``stretch_over_limit_pieces`` counts the pieces still above the limit. Nothing is clamped: the
   metric is that of the UVs written out.

Artifact (the sheets stage consumes it; vertices are the flattened cut mesh's, one per piece corner
fan, faces in the cut mesh's order):

* ``V`` (n,3) 3-D positions, ``F`` (m,3);
* ``vertex_fields``: ``uv`` (n,2) float64 plane positions in model units × ``scale``; each piece is
  rotated to its principal axes and the pieces are laid out side by side in shelves
  (``arrays["piece_offset"]`` the translation applied to each piece after the rotation);
  ``source_vertex`` (n,) int64 developed-mesh vertex; ``cut_vertex`` (n,) int64 vertex of the input cut
  mesh it descends from; ``energy``, ``ruling``, ``seam`` carried over from the cut mesh when present;
* ``face_fields``: ``piece`` (m,) int64 0..P−1, ``component`` (m,) the cut stage's component,
  ``log_area_ratio`` (m,) log(A_uv / (scale² A_3d));
* ``arrays``: ``boundary_edges`` (nb,2) int64 directed vertex pairs, piece after piece, each piece's
  loop in order with the piece on the left (counter-clockwise in the plane); ``loop_offsets`` (P+1,)
  piece ``p`` owns rows ``loop_offsets[p]:loop_offsets[p+1]``; ``boundary_piece`` (nb,);
  ``boundary_partner`` (nb,2) int64 ``(piece, edge index within that piece's loop)`` of the other copy
  of a glued edge, ``(−1, −1)`` for an original boundary edge; ``partner_row`` (nb,) row of the partner
  or −1; ``fold_edges`` (k,2) int64 vertex pairs of interior edges with |dihedral| > ``fold_tolerance_deg``
  and ``fold_angle`` (k,) their signed dihedral angle in radians (mountain > 0; from the 3-D positions,
  i.e. the developed mesh); ``piece_offset`` (P,2).
* ``metrics``: pieces, smallest_piece_faces, flipped_triangles, overlap_area_fraction,
  area_distortion_mean/max (|log area ratio|), stretch_p95/max (max(σ1, 1/σ2)), seam_mismatch_max
  (relative length mismatch over glued pairs), abs_K_p99 (|angle defect| of the developed mesh away from
  seams: cut-boundary vertices, seam vertices and their 1-rings excluded), turning_error_max
  (|Σk̃ − 2π|), splits, cones_cut, cracks_glued, tips_extended, turning_clamped, strict_rounds,
  pieces_merged, stretch_cuts, stretch_over_limit_pieces, unresolved_pieces, faces_flattened (faces
  passed to a BFF/LSCM solve over the whole run, undone trials included), faces, vertices. Wall time is
  in the manifest (the engine adds it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face, vertex
from pipeline.config import StageConfig
from pipeline.geometry.parameterization import netedits
from pipeline.geometry.parameterization.flatstate import CutState

NAME = "flatten"
DESCRIPTION = "BFF (or LSCM) per disk piece, crack gluing, overlap removal and stretch refinement by extra cuts"
INPUTS = ("cut",)

ARTIFACT = ArtifactSchema(
    vertex_fields=(
        vertex("uv", "float64", (2,), "plane position (model units x scale), pieces laid out in shelves"),
        vertex("source_vertex", "int64", (), "developed-mesh vertex"),
        vertex("cut_vertex", "int64", (), "vertex of the input cut mesh it descends from"),
        vertex("energy", "float64", (), "carried over from the cut mesh", optional=True),
        vertex("ruling", "float64", (3,), "carried over from the cut mesh", optional=True),
        vertex("seam", "uint8", (), "carried over from the cut mesh", optional=True),
    ),
    face_fields=(
        face("piece", "int64", (), "piece 0..P-1"),
        face("component", "int64", (), "the cut stage's component", optional=True),
        face("log_area_ratio", "float64", (), "log(A_uv / (scale^2 A_3d))"),
    ),
    arrays=(
        array("boundary_edges", "int64", ("b", 2), "directed boundary edges, piece after piece, piece on the left"),
        array("loop_offsets", "int64", ("P+1",), "piece p owns boundary rows loop_offsets[p]:loop_offsets[p+1]"),
        array("boundary_piece", "int64", ("b",), "piece of each boundary row"),
        array("boundary_partner", "int64", ("b", 2), "(piece, edge in its loop) of the glued copy, (-1,-1) if none"),
        array("partner_row", "int64", ("b",), "row of the glued copy or -1"),
        array("fold_edges", "int64", ("e", 2), "interior edges bending more than fold_tolerance_deg"),
        array("fold_angle", "float64", ("e",), "their signed dihedral angle (rad, mountain > 0)"),
        array("piece_offset", "float64", ("P", 2), "translation applied to each piece after its rotation"),
    ),
    metrics={"pieces": "pieces", "stretch_max": "largest isometric stretch max(s1, 1/s2)",
             "overlap_area_fraction": "area covered twice over the total area"})


class Config(StageConfig):
    method: Literal["bff", "lscm"] = Field("bff", description="bff: Boundary First Flattening (zero boundary "
                                           "scale factors); lscm: least-squares conformal maps (baseline)")
    scale: float = Field(1.0, gt=0, description="UVs are the input's units times this")
    remove_overlaps: bool = Field(True, description="split overlapping pieces along an extra cut")
    max_splits: int = Field(1000, ge=0, description="at most this many overlap splits, merges and strict rounds")
    overlap_tolerance: float = Field(1e-6, ge=0, description="a piece counts as overlapping when the area "
                                     "covered twice exceeds this fraction of its area")
    min_piece_faces: int = Field(20, ge=1, description="no piece smaller than this (merge or re-cut)")
    reglue_cracks: bool = Field(True, description="weld cut-edge copies that land within crack_tolerance")
    crack_tolerance: float = Field(0.03, ge=0, description="gap between the two copies, relative to the edge "
                                   "length, below which a slit is zipped shut")
    cut_cones_above: float | None = Field(0.1, gt=0, description="interior vertices whose |angle defect| "
                                          "(rad) exceeds this are joined to the boundary by a shortest extra "
                                          "cut (conformal maps blow up around strong cones); null: off. Keep it "
                                          "above crack_tolerance, or the slit is zipped shut again")
    max_boundary_angle_deg: float | None = Field(360.0, gt=180, le=360, description="BFF: a boundary vertex "
                                                 "whose angle in the plane would exceed this (its two edges cross, "
                                                 "e.g. a slit tip at a saddle) gets this angle, the difference "
                                                 "taken from its loop neighbours; null: pure BFF")
    extend_tips_above_deg: float = Field(0.5, ge=0, description="before that, boundary vertices whose plane "
                                         "angle exceeds 360° by more than this are cut through: the cut is "
                                         "extended along the edge that halves their angle")
    tip_extensions: int = Field(10, ge=0, description="rounds of such extensions")
    stuck_boundary_angle_deg: float = Field(350.0, gt=180, le=360, description="a piece that still overlaps, "
                                            "is too small to split and cannot be welded to a neighbour is "
                                            "re-flattened with this limit on its boundary angles")
    crack_angle_tolerance: float = Field(0.05, ge=0, description="a slit is zipped only while the vertex "
                                         "that becomes interior has |angle defect| (rad) at most this (BFF "
                                         "spreads such small cones with little distortion)")
    stretch_limit: float | None = Field(1.05, gt=1, description="a piece whose largest triangle stretch "
                                        "max(σ1, 1/σ2) exceeds this gets an extra cut from its worst interior "
                                        "vertex to its boundary, or is split in two (pieces stay ≥ min_piece_faces); "
                                        "null: off")
    max_stretch_cuts: int = Field(100, ge=0, description="at most this many such changes")
    fold_tolerance_deg: float = Field(0.05, ge=0, description="interior edges bending more than this are folds")
    layout_gap: float = Field(0.05, ge=0, description="gap between laid-out pieces, relative to the largest piece")


def _layout(uv, F, piece, P, gap_rel):
    """Rotate each piece so its principal axis is horizontal, then place the pieces in shelves (rows)
    side by side. Returns (uv, offsets (P,2)) — the offset is applied after the rotation."""
    n = len(uv)
    vpiece = np.full(n, -1, dtype=np.int64)
    vpiece[F.ravel()] = np.repeat(piece, 3)
    uv = uv.copy()
    for p in range(P):
        sel = vpiece == p
        X = uv[sel] - uv[sel].mean(axis=0)
        w, U = np.linalg.eigh(X.T @ X)
        R = U[:, ::-1]
        if np.linalg.det(R) < 0:
            R[:, 1] *= -1
        uv[sel] = X @ R
    lo = np.full((P, 2), np.inf)
    hi = np.full((P, 2), -np.inf)
    np.minimum.at(lo, vpiece, uv)
    np.maximum.at(hi, vpiece, uv)
    size = hi - lo
    gap = gap_rel * float(size.max()) if P else 0.0
    width = max(float(np.sqrt((size[:, 0] + gap) @ (size[:, 1] + gap)) * 1.3), float(size[:, 0].max()))
    off = np.zeros((P, 2))
    x = y = row_h = 0.0
    for p in range(P):
        if x > 0 and x + size[p, 0] > width:
            x, y, row_h = 0.0, y + row_h + gap, 0.0
        off[p] = (x - lo[p, 0], y - lo[p, 1])
        x += size[p, 0] + gap
        row_h = max(row_h, size[p, 1])
    return uv + off[vpiece], off


# --------------------------------------------------------------------------- the stage


def _local(state, clamp: bool = True):
    """The part of the state the next solve touches: a sub-state of the pending pieces and their
    neighbours (so a piece whose fixed glued lengths leave too little freedom can take them in), or
    the state itself when that is most of it."""
    pending = state.pending(clamp)
    region = state.neighbours(pending)[state.layout.piece]
    if region.sum() > 0.5 * len(region):
        return state
    return state.extract(region)


def _settle(state, config, counts):
    """After a change of the cut: cut strong cones, flatten what changed, cut through crossing slit
    tips — on a sub-state of the changed pieces, spliced back. Returns the layout."""
    local = _local(state)
    if config.cut_cones_above is not None:
        counts["cones"] += netedits.cut_cones(local, config.cut_cones_above)
    local.solve()
    if config.method == "bff" and config.max_boundary_angle_deg is not None:
        lo = -np.pi - np.deg2rad(config.extend_tips_above_deg)
        for _ in range(config.tip_extensions):
            k = netedits.extend_tips(local, lo)
            if not k:
                break
            counts["tips"] += k
            local.solve()
    return state.splice(local) if local is not state else state.layout


def _remove_overlaps(state, config, counts, bar) -> int:
    """Split overlapping pieces (welding or re-flattening those too small to split) until every piece
    is overlap-free or the budget runs out. Returns the number of pieces left overlapping."""
    strict_ok = config.method == "bff" and config.max_boundary_angle_deg is not None
    stuck = 0
    while config.remove_overlaps and counts["splits"] + counts["merged"] + counts["strict"] < config.max_splits:
        k, stuck = netedits.split_overlapping(state, state.layout, config.overlap_tolerance,
                                              config.min_piece_faces, strict_ok)
        if not k:
            break
        if k == -2:   # no split possible: stricter boundary angles for the stuck pieces
            counts["strict"] += 1
        elif k < 0:   # no split possible: a small piece was welded to a neighbour instead
            counts["merged"] += 1
        else:
            counts["splits"] += k
        lay = _settle(state, config, counts)
        bar.set_description(f"flatten: {lay.n_pieces} pieces")
        bar.update()
    return stuck


class _NoBar:
    def set_description(self, *_):
        pass

    def update(self, *_):
        pass


def _stretch_step(state, config, counts, tried, skip) -> bool:
    """One stretch refinement (:func:`pipeline.geometry.parameterization.netedits.cut_stretch`) of the worst piece, on a
    sub-state of it and its neighbours, followed by overlap removal there; spliced back only when the
    sub-state's largest stretch drops and its re-flattened pieces are overlap-free. Returns False when
    no piece above the limit is left to try."""
    from pipeline.geometry.parameterization.bff import piece_overlap

    lay = state.layout
    worst = np.full(lay.n_pieces, -1.0)
    np.maximum.at(worst, lay.piece[~skip], state.stretch[~skip])
    p = int(np.argmax(worst))
    if worst[p] <= config.stretch_limit:
        return False
    target = lay.piece == p
    single = np.zeros(lay.n_pieces, dtype=bool)
    single[p] = True
    region = state.neighbours(single)[lay.piece]
    sub = state.extract(region)
    sub_skip = ~target[region]
    step = netedits.cut_stretch(sub, sub.layout, config.stretch_limit, config.min_piece_faces, tried, sub_skip)
    if step is None:
        skip |= target
        return True
    _, kind = step
    trial = dict(counts)
    _settle(sub, config, trial)
    _remove_overlaps(sub, config, trial, _NoBar())     # a cut slit at a saddle may overlap: split it
    ok = sub.stretch.max() < state.stretch[region].max() - 1e-9
    slay = sub.layout
    for q in np.unique(slay.piece[sub.touched]).tolist() if ok else []:
        sel = slay.piece == q
        ov = piece_overlap(sub.uv, sub.F[sel], slay.loops[q])
        if ov["overlap_area"] > config.overlap_tolerance * ov["area"] or len(ov["flipped"]):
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


def _refine(state, config, counts, bar) -> int:
    """Overlap removal, then stretch refinement of the worst piece while it helps (each kept change
    lowers the largest stretch of the pieces it touched and leaves them overlap-free, so the overall
    maximum never rises). Returns the number of pieces left overlapping."""
    stuck = _remove_overlaps(state, config, counts, bar)
    if config.stretch_limit is None:
        return stuck
    tried: set = set()
    skip = np.zeros(len(state.F), dtype=bool)
    for _ in range(config.max_stretch_cuts * 4):
        if counts["stretch"] >= config.max_stretch_cuts or not _stretch_step(state, config, counts, tried, skip):
            break
        bar.update()
    return stuck


def _flatten_net(state, config, counts, bar) -> None:
    """Steps 0–5 of the module docstring on the state (flattened at the end)."""
    if config.cut_cones_above is not None:
        counts["cones"] += netedits.cut_cones(state, config.cut_cones_above)
    state.solve(clamp=False)
    bar.update()
    if config.reglue_cracks and config.crack_tolerance > 0:
        for _ in range(5):
            k = netedits.zip_cracks(state, config.crack_tolerance, config.crack_angle_tolerance)
            if not k:
                break
            counts["cracks"] += k
            state.solve(clamp=False)
            bar.update()
    lay = _settle(state, config, counts)
    for _ in range(100):
        k = netedits.merge_small(state, lay, config.min_piece_faces)
        if not k:
            break
        counts["merged"] += k
        lay = _settle(state, config, counts)
        bar.update()
    _refine(state, config, counts, bar)


def _away_from_seams(V, F, lay, seam, E):
    """Interior vertices that are neither seam vertices nor their 1-ring neighbours."""
    bmask = np.zeros(len(V), dtype=bool)
    bmask[lay.bedges[:, 0]] = True
    near = seam.copy()
    near[E[seam[E[:, 0]], 1]] = True
    near[E[seam[E[:, 1]], 0]] = True
    return bmask, ~bmask & ~near


def _metrics(state, config, counts, uv, seam, E) -> tuple[dict, np.ndarray]:
    """The stage's metrics on the final UVs (model units × scale; see the module docstring) and the
    per-face log area ratio."""
    from pipeline.geometry.parameterization.bff import glue_mismatch, piece_overlap, signed_uv_areas
    from pipeline.geometry.core.quantities import angle_defect, face_areas

    lay, V, F = state.layout, state.V, state.F
    P = lay.n_pieces
    A3 = face_areas(V, F) * config.scale ** 2
    Auv = signed_uv_areas(uv, F)
    logr = np.log(np.maximum(np.abs(Auv), 1e-300) / A3)
    stretch = netedits.face_stretch(V * config.scale, F, uv)
    worst = np.zeros(P)
    np.maximum.at(worst, lay.piece, stretch)
    overlap, stuck = 0.0, 0
    for p in range(P):
        ov = piece_overlap(uv, F[lay.piece == p], lay.loops[p])
        overlap += ov["overlap_area"]
        stuck += (ov["overlap_area"] > config.overlap_tolerance * ov["area"]) or len(ov["flipped"]) > 0
    mism = glue_mismatch(uv, lay)
    bmask, away = _away_from_seams(V, F, lay, seam, E)
    K = angle_defect(V, F, boundary_mask=bmask)
    sizes = np.bincount(lay.piece, minlength=P)
    turning = np.array([state.k_target[L].sum() for L in lay.loops])
    return {
        "pieces": P, "smallest_piece_faces": int(sizes.min()) if P else 0,
        "flipped_triangles": int((Auv <= 0).sum()),
        "overlap_area_fraction": overlap / max(float(A3.sum()), 1e-300),
        "area_distortion_mean": float(np.abs(logr).mean()), "area_distortion_max": float(np.abs(logr).max()),
        "stretch_p95": float(np.percentile(stretch, 95)), "stretch_max": float(stretch.max()),
        "seam_mismatch_max": float(mism.max()) if len(mism) else 0.0,
        "abs_K_p99": float(np.percentile(np.abs(K[away]), 99)) if away.any() else 0.0,
        "turning_error_max": float(np.abs(turning - 2 * np.pi).max()) if P else 0.0,
        "splits": counts["splits"], "cones_cut": counts["cones"], "tips_extended": counts["tips"],
        "strict_rounds": counts["strict"], "turning_clamped": int(state.clamped.sum()),
        "cracks_glued": counts["cracks"], "pieces_merged": counts["merged"], "stretch_cuts": counts["stretch"],
        "stretch_over_limit_pieces": int((worst > config.stretch_limit).sum()) if config.stretch_limit else 0,
        "unresolved_pieces": int(stuck), "faces_flattened": state.solved_faces,
        "faces": len(F), "vertices": len(V),
    }, logr


def _artifact(state, config, cut, uv, logr, metrics, E, fe) -> MeshArtifact:
    """Laid-out UVs, the partner table, folds and the carried-over fields (see the module docstring)."""
    from pipeline.geometry.core.quantities import dihedral_angles

    lay, V, F = state.layout, state.V, state.F
    uv_laid, offset = _layout(uv, F, lay.piece, lay.n_pieces, config.layout_gap)
    rows = lay.partner
    local = np.arange(len(rows)) - lay.offsets[lay.bpiece]
    partner = np.full((len(rows), 2), -1, dtype=np.int64)
    g = rows >= 0
    partner[g, 0] = lay.bpiece[rows[g]]
    partner[g, 1] = local[rows[g]]
    theta = dihedral_angles(V, F, (E, fe))
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    fold = (cnt == 2) & (np.abs(theta) > np.deg2rad(config.fold_tolerance_deg))
    vfields = {"uv": uv_laid, "source_vertex": state.src, "cut_vertex": state.origin}
    for name in ("energy", "ruling", "seam"):
        if name in cut.vertex_fields:
            vfields[name] = np.asarray(cut.vertex_fields[name])[state.origin]
    ffields = {"piece": lay.piece.astype(np.int64), "log_area_ratio": logr}
    if "component" in cut.face_fields:
        ffields["component"] = np.asarray(cut.face_fields["component"], dtype=np.int64)
    arrays = {"boundary_edges": lay.bedges, "loop_offsets": lay.offsets.astype(np.int64),
              "boundary_piece": lay.bpiece.astype(np.int64), "boundary_partner": partner,
              "partner_row": rows.astype(np.int64), "fold_edges": E[fold], "fold_angle": theta[fold],
              "piece_offset": offset}
    info_json = {"method": config.method, "scale": config.scale, "units": "input units x scale"}
    return MeshArtifact(V=V, F=F, vertex_fields=vfields, face_fields=ffields, arrays=arrays,
                        metrics=metrics, info=info_json)


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Flatten ``inputs['cut']`` (a cut mesh of disk pieces, see the cut stage) into overlap-free pieces."""
    from pipeline.geometry.parameterization.bff import piece_layout
    from pipeline.geometry.core.topology import unique_edges

    cut = inputs["cut"]
    V_in, F_in = np.asarray(cut.V), np.asarray(cut.F)
    src_in = np.asarray(cut.vertex_fields.get("source_vertex", np.arange(len(V_in))), dtype=np.int64)
    try:
        piece_layout(F_in, len(V_in), src_in)
    except ValueError as exc:
        raise ValueError(f"flatten: the cut mesh is not a set of topological disks ({exc}); "
                         "run the cut stage first") from None
    state = CutState(V_in, F_in, src_in, cut.vertex_fields.get("seam"), method=config.method,
                     max_angle_deg=config.max_boundary_angle_deg, stuck_angle_deg=config.stuck_boundary_angle_deg)
    counts = {"splits": 0, "cracks": 0, "merged": 0, "cones": 0, "tips": 0, "strict": 0, "stretch": 0}
    with context.progress(total=None, desc="flatten", unit="pass") as bar:
        _flatten_net(state, config, counts, bar)
    uv = state.uv * config.scale
    E, fe = unique_edges(state.F)
    seam = np.asarray(cut.vertex_fields["seam"])[state.origin].astype(bool) if "seam" in cut.vertex_fields \
        else np.zeros(len(state.origin), dtype=bool)
    metrics, logr = _metrics(state, config, counts, uv, seam, E)
    return _artifact(state, config, cut, uv, logr, metrics, E, fe)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The pieces laid out in the plane, coloured by log area distortion, outlines in black."""
    from matplotlib.collections import LineCollection, PolyCollection

    from pipeline.reports.preview import preview_figure, save_png

    uv, F = artifact.vertex_fields["uv"], artifact.F
    val = artifact.face_fields["log_area_ratio"]
    lim = max(float(np.abs(val).max()), 1e-6)
    plt, fig = preview_figure((7.0, 5.0))
    ax = fig.add_subplot(111)
    coll = PolyCollection(uv[F], array=val, cmap="coolwarm", edgecolors="none")
    coll.set_clim(-lim, lim)
    ax.add_collection(coll)
    be = artifact.arrays["boundary_edges"]
    ax.add_collection(LineCollection(uv[be], colors="k", linewidths=0.6))
    fe = artifact.arrays["fold_edges"]
    if len(fe):
        ax.add_collection(LineCollection(uv[fe], colors=(0, 0, 0, 0.25), linewidths=0.3))
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.set_axis_off()
    fig.colorbar(coll, ax=ax, shrink=0.7, label="log(A_uv / A_3d)")
    m = artifact.metrics
    ax.set_title(f"flatten: {int(m['pieces'])} pieces, stretch p95 {m['stretch_p95']:.4f} max "
                 f"{m['stretch_max']:.4f}, overlap {100 * m['overlap_area_fraction']:.2f} %", fontsize=9)
    fig.tight_layout()
    save_png(fig, path)


def figures(artifact: MeshArtifact, folder: Path) -> list[tuple[str, str]]:
    """The run report's pictures of this stage, drawn into ``folder``: the laid-out pieces coloured by
    their log area distortion, outlines in black. Returns ``[(title, file name relative to folder)]``."""
    from pipeline.reports.plots import plot_uv_pieces

    piece = artifact.face_fields["piece"]
    plot_uv_pieces(artifact.vertex_fields["uv"], artifact.F, piece, artifact.face_fields["log_area_ratio"],
                   folder / "pieces.png", boundary_edges=artifact.arrays.get("boundary_edges"),
                   title=f"flatten: {len(np.unique(piece))} pieces, log area ratio (uv / 3-D)",
                   value_label="log(A_uv / A_3d)")
    return [("Flattened pieces (log area distortion)", "pieces.png")]
