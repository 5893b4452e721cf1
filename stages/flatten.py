"""flatten: lay every disk piece of the cut mesh flat, overlap-free, with glued edges matching (thesis §7.3.3).

Method (config ``method``): Boundary First Flattening with zero boundary scale factors (one shared
length per glued edge pair) or LSCM as a baseline. True lengths: UVs are in the input's units times
``scale``; nothing is area-normalised. In order (:mod:`pipeline.geometry.parameterization.refine` has
the details; every change of the cut re-flattens only the pieces it changed):

0. cut strong cones (``cut_cones_above``) to the boundary and flatten all pieces jointly;
1. zip slits whose two sides land on each other shut (``reglue_cracks``, Figure 7.16 bottom);
2. cut through slit tips whose two edges would cross, clamp what is left (``max_boundary_angle_deg``);
3. weld pieces under ``min_piece_faces`` to a neighbour;
4. split overlapping pieces along an extra cut (``remove_overlaps``): by default a minimum cut near the
   two overlapping faces' geodesic Voronoi boundary, cheap along creases and welded seams
   (``split_method``, ``split_crease_deg``, ``split_crease_cost``, ``split_band``), so the extra cut is
   short and follows creases (cut there, they need no score line); every split of steps 5 and 6 too;
5. cut or split the worst-stretched piece while its stretch exceeds ``stretch_limit`` and that helps;
6. resolve what is left (``resolve``): split each piece still overlapping or over ``stretch_limit``
   through its clamped slit tips, from its uncut cones or in two, re-flatten the net, and as a last
   resort split the piece into its triangles; a piece left bad stops the run with a message naming it;
7. join neighbouring pieces, smallest first, while their union flattens overlap-free within
   ``stretch_limit`` (``join_pieces``);
8. (``fair_outlines``, on by default) fair the outlines
   (:mod:`pipeline.geometry.parameterization.fairing`): hand the
   corner fans of teeth of a zigzag seam to the piece on the other side while that lowers the summed
   outline turn and both pieces stay overlap-free within ``stretch_limit``, then relax the seam
   vertices along the surface towards the midpoints of their seam neighbours (``fair_relax_sweeps``);

then measure the net (:mod:`pipeline.geometry.parameterization.metrics`) and lay the pieces out in the
plane (:mod:`pipeline.geometry.parameterization.layout`).

Artifact (the sheets stage consumes it; vertices are the flattened cut mesh's, one per piece corner
fan, faces in the cut mesh's order; step 8's flips re-triangulate a few nearly flat face pairs, so a
face's vertices may differ from the cut mesh's there, and its relaxation moves seam vertices along the
surface, within ``fair_max_deviation`` of it):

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
  (|Σk̃ − 2π|), outline_turn_mean_deg and outline_turn_over_30_share (how smooth the outlines are:
  mean |turn| per outline vertex in degrees and the share turning more than 30°, corners where three
  or more pieces meet excepted), splits, cones_cut, cracks_glued, tips_extended, turning_clamped, strict_rounds,
  pieces_merged, stretch_cuts, resolution_edits, shattered_faces, pieces_joined, outline_fans_moved, seam_vertex_moves, stretch_over_limit_pieces,
  unresolved_pieces, faces_flattened (faces
  passed to a BFF/LSCM solve over the whole run, undone trials included), faces, vertices. Wall time is
  in the manifest (the engine adds it).
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face, vertex
from pipeline.config import StageConfig
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.parameterization.layout import shelf_layout
from pipeline.geometry.parameterization.metrics import flatten_metrics, fold_edges
from pipeline.geometry.parameterization.pieces import partner_table
from pipeline.geometry.parameterization.refine import RefineSettings, cut_state, flatten_net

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
    resolve: bool = Field(True, description="then split what is still overlapping or over stretch_limit "
                          "(through clamped slit tips, from uncut cones, or in two) until every piece is "
                          "overlap-free and within the limit, down to single triangles if need be; a piece "
                          "that cannot be resolved stops the run with a message naming it. false: leave "
                          "such pieces and count them (unresolved_pieces, stretch_over_limit_pieces)")
    join_pieces: bool = Field(True, description="last, weld neighbouring pieces (smallest first) whose union "
                              "is a disk that flattens overlap-free within stretch_limit: fewer, larger pieces")
    join_max_fold_deg: float | None = Field(90.0, ge=0, description="join two pieces only where the faces on "
                                            "either side of their shared edges fold by at most this (degrees): "
                                            "a joined crease is folded on the score line the sheets stage draws "
                                            "there instead of glued with tabs, and folds up to a right angle "
                                            "are ordinary ones; null: any fold")
    fair_outlines: bool = Field(True, description="last, smooth the outlines (mean turn per outline vertex on "
                                "spot, bunny, mountain and the design cage 27 / 27 / 23 / 18° -> 19 / 19 / 14 / 9°, "
                                "docs/decisions.md): where a seam between two pieces "
                                "zigzags, hand the corner fan of a piece that juts out (1 to fair_max_fan faces) to "
                                "the other piece when that lowers the summed turn of the outlines and both still "
                                "flatten overlap-free within stretch_limit; cones (|K| above crack_angle_tolerance), "
                                "junctions and the mesh boundary stay on the seam")
    fair_max_fold_deg: float = Field(20.0, ge=0, le=180, description="move a fan only where the seam edges it "
                                     "welds fold by at most this (degrees): a crease (the sheets' crease_deg, 20°) "
                                     "stays a seam instead of becoming a score line inside a piece")
    fair_max_fan: int = Field(3, ge=1, description="largest fan (faces) handed over at once")
    fair_flip_max_deg: float = Field(5.0, ge=0, le=30, description="a two-face fan whose faces fold by at most "
                                     "this (degrees) along their shared edge may be re-triangulated by flipping that "
                                     "edge first, so the seam runs straight past the tooth (the surface moves by "
                                     "about half an edge length times the sine of the fold there); 0: no flips")
    fair_relax_sweeps: int = Field(12, ge=0, description="then this many sweeps moving every other seam vertex "
                                   "between two pieces half way to the midpoint of its seam neighbours, along the "
                                   "surface (it stays on a face of its old star), where no vertex inside a piece "
                                   "becomes a cone (|K| above 1e-3) and the pieces still flatten overlap-free within "
                                   "stretch_limit; 0: off")
    fair_max_deviation: float = Field(5e-4, ge=0, description="a relaxed seam vertex's new faces stay within "
                                      "this distance of its old ones, relative to the bounding-box diagonal")
    split_method: Literal["mincut", "voronoi"] = Field(
        "mincut", description="how the splits of overlapping or over-stretched pieces choose their cut: mincut, a "
        "minimum cut between the two seed faces' sides near their geodesic Voronoi boundary where crossing an edge "
        "costs its length, times split_crease_cost along creases and welded seams (short cuts that follow creases; "
        "the level sets below as fallback); voronoi: level sets of the difference of the seeds' distances")
    split_crease_deg: float = Field(20.0, ge=0, le=180, description="mincut: an interior edge whose |dihedral| "
                                    "exceeds this (degrees) is a crease (the sheets' crease_deg, 20°)")
    split_crease_cost: float = Field(0.1, gt=0, le=1, description="mincut: cutting along a crease or a welded "
                                     "seam costs this times its length (1 elsewhere)")
    split_band: float = Field(0.5, gt=0, lt=1, description="mincut: faces whose distances from the two seeds "
                              "differ by at least this times the seeds' distance stay with the nearer seed "
                              "(tried again with half of it)")
    fold_tolerance_deg: float = Field(0.05, ge=0, description="interior edges bending more than this are folds")
    layout_gap: float = Field(0.05, ge=0, description="gap between laid-out pieces, relative to the largest piece")


def refine_settings(config: Config) -> RefineSettings:
    """The geometry settings of ``config``: the fields of
    :class:`~pipeline.geometry.parameterization.refine.RefineSettings`, read from the config fields of
    the same names."""
    return RefineSettings(**{f.name: getattr(config, f.name) for f in fields(RefineSettings)})


def _artifact(state, config, cut, uv_laid, offset, logr, metrics, E, fe) -> MeshArtifact:
    """Laid-out UVs, the partner table, folds and the carried-over fields (see the module docstring)."""
    lay, V, F = state.layout, state.V, state.F
    fold, theta = fold_edges(V, F, E, fe, config.fold_tolerance_deg)
    vfields = {"uv": uv_laid, "source_vertex": state.src, "cut_vertex": state.origin}
    for name in ("energy", "ruling", "seam"):
        if name in cut.vertex_fields:
            vfields[name] = np.asarray(cut.vertex_fields[name])[state.origin]
    ffields = {"piece": lay.piece.astype(np.int64), "log_area_ratio": logr}
    if "component" in cut.face_fields:
        ffields["component"] = np.asarray(cut.face_fields["component"], dtype=np.int64)
    arrays = {"boundary_edges": lay.bedges, "loop_offsets": lay.offsets.astype(np.int64),
              "boundary_piece": lay.bpiece.astype(np.int64), "boundary_partner": partner_table(lay),
              "partner_row": lay.partner.astype(np.int64), "fold_edges": E[fold], "fold_angle": theta[fold],
              "piece_offset": offset}
    info_json = {"method": config.method, "scale": config.scale, "units": "input units x scale"}
    return MeshArtifact(V=V, F=F, vertex_fields=vfields, face_fields=ffields, arrays=arrays,
                        metrics=metrics, info=info_json)


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Flatten ``inputs['cut']`` (a cut mesh of disk pieces, see the cut stage) into overlap-free pieces."""
    cut = inputs["cut"]
    V, F = np.asarray(cut.V), np.asarray(cut.F)
    src = np.asarray(cut.vertex_fields.get("source_vertex", np.arange(len(V))), dtype=np.int64)
    settings = refine_settings(config)
    try:
        state = cut_state(V, F, src, cut.vertex_fields.get("seam"), settings)
    except ValueError as exc:
        raise ValueError(f"flatten: the cut mesh is not a set of topological disks ({exc}); "
                         "run the cut stage first") from None
    with context.progress(total=None, desc="flatten", unit="pass") as bar:
        counts = flatten_net(state, settings, bar)
    if counts["shattered"]:
        context.note(f"{counts['shattered']} faces could only be flattened within stretch_limit "
                     f"{config.stretch_limit} as single-triangle pieces (the surface is far from developable "
                     "there); a longer develop schedule gives fewer, larger pieces")
    uv = state.uv * config.scale
    seam = np.asarray(cut.vertex_fields["seam"])[state.origin].astype(bool) if "seam" in cut.vertex_fields \
        else np.zeros(len(state.origin), dtype=bool)
    E, fe = unique_edges(state.F)
    metrics, logr = flatten_metrics(state, counts, uv, seam, E, config.scale, config.overlap_tolerance,
                                    config.stretch_limit)
    uv_laid, offset = shelf_layout(uv, state.F, state.layout.piece, state.layout.n_pieces, config.layout_gap)
    return _artifact(state, config, cut, uv_laid, offset, logr, metrics, E, fe)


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
