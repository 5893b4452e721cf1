"""strips: ruling lines and planar-quad strips of the developed mesh (thesis §7.1).

Edges whose |dihedral angle| is at most ``dihedral_tol_deg`` are flat and removed; what is left of a
discrete developable mesh is a set of PQ strips (Definition 7.2) whose bent edges chain through hinge
vertices into ruling lines (Lemmas 7.1–7.2).  A strip is a flat region bounded by exactly two rulings;
a patch is a maximal sequence of strips sharing rulings (the input of the milling stage: one ruled
surface per patch); other flat regions are kept as planar polygons.  Rules in
:mod:`pipeline.geometry.rulings.edge_strips`.  An edge patch is split where one of its strips twists past ``max_strip_twist_deg``
(:mod:`pipeline.geometry.rulings.patches`).

A flowed mesh is developable only up to the flow's tolerance: many of its flat vertices are bent
stars rather than hinges, so bent edges rarely chain into rulings.  With ``method: auto`` (default)
the ``field`` patches below of at least ``field_patch_min_area`` spacing² are laid first (large smooth
developable regions: one patch each), then rulings are *traced* over the faces no patch covers
(:mod:`pipeline.geometry.rulings.tracing`, :mod:`pipeline.geometry.rulings.traced_strips`):
straightest geodesics turned until the normal is constant along them, seeded along transverse
spines, cut to their straight parts, turned towards planar strips; a traced patch only holds strips
that twist less than ``max_strip_twist_deg``.  ``method: edges`` is the edge extraction alone,
``traced`` the tracing alone.  ``method: field`` keeps the edge patches of ``auto`` of at least
8 h² (h the mean edge length; smaller ones are chance alignments of an irregular triangulation) and
replaces the tracing by :mod:`pipeline.geometry.rulings.field_patches`: the other faces are split into
regions at seams, creases and jumps of the smoothed shape-operator ruling field, a scalar field whose
level sets follow the rulings is solved per region, and the straight parts of its level sets, linked
level to level, split where a strip twists more than ``max_strip_twist_deg`` and extended by one
ruling at each end, are the patches' rulings (stored like traced ones); the field is by default the
one-ring field turned face by face until the normal is constant along it (``field_source``).  Alone
it covers less of a flowed mesh than ``auto`` (docs/decisions.md).
Rulings are ``trace_spacing`` apart in mesh units, or ``trace_spacing_mm`` on a part of ``diagonal_mm``.
With ``planar_patches`` (``auto``, ``traced``) the large planar regions no patch covers get parallel
level-set rulings along their largest extent (``patches.planar_patches``) instead of staying polygons.

With ``planarize`` (default on) every strip quad — consecutive rulings ``(A_i, B_i, B_{i+1}, A_{i+1})``
of a patch — is then made planar (:mod:`pipeline.geometry.rulings.planarize`): the ruling end points
move as little as possible (least squares, a point shared by rulings or patches once), each by at most
``planarize_max_move`` of the bounding diagonal; quads that would need more are left as they are.  The
strips (and the piecewise-linear milling surfaces through them) are then exactly developable.  The
quads' planarity, the distance between their diagonals over their mean length, is reported as
``quad_planarity_max`` / ``quad_planarity_mean`` (with planarize also ``*_before``, and the moves
``planarize_move_max`` / ``planarize_move_over_diag``, ``planarize_released``).  Last, a strip whose quad
lies farther from the mesh than ``trace_max_deviation``, or that planarize left non-planar, is taken out,
its patch split there (``strips_off_mesh``, ``strips_non_planar``; ``strip_deviation`` per strip kept),
and so is a strip lying wholly over a larger patch's strips (``strips_overlapping``: that surface would
be milled and written to STEP twice).  ``strip_union_share`` is the share of the mesh the quads cover,
overlaps counted once.

With ``residual_alignment_deg`` set and the develop stage's ruling field and energy, bent edges in
developable areas (energy ≤ ``residual_energy``) that run more than ``residual_alignment_deg`` off
the ruling field and bend less than ``crease_deg`` are *residual*: treated as flat, so edge strips
span them, and their bend is reported as the strips' planarity error (metric ``edges_residual``).
The tables below are built by :mod:`pipeline.geometry.rulings.strip_tables`.

Artifact (a MeshArtifact of the developed mesh, so the milling stage can reach the surface):

* ``vertex_fields``: ``class`` (0 flat, 1 hinge, 2 boundary end, 3 seam), plus ``ruling`` if the
  input had it;
* ``face_fields``: ``region`` (flat region), ``patch`` (-1 outside patches), ``strip`` (global strip
  index: patch p's strips are ``patch_ptr[p] - p + j``; -1 outside), ``is_strip``;
* ``arrays``, per ruling (edge chains first, then the traced rulings): ``ruling_ends`` (k,2,3; moved by
  planarize, ``ruling_end_move`` (k,2) how far, and with them the polylines, lengths, directions,
  straightness and ``strip_planarity``),
  ``ruling_end_vertices`` (k,2; -1 for traced rulings), ``ruling_traced``, ``ruling_points`` /
  ``ruling_point_ptr`` (CSR polylines), ``ruling_vertices`` / ``ruling_ptr`` (CSR vertex chains, empty
  for traced rulings), ``ruling_straightness`` (edge chain: distance of its vertices to the end-point
  line; traced: distance of the geodesic to the ruling line), ``ruling_length``, ``ruling_direction``,
  ``ruling_regions`` (k,2; -1 for traced), ``ruling_dihedral``, ``ruling_crease``;
  per patch: ``patch_rulings`` / ``patch_reversed`` / ``patch_ptr`` (CSR: ordered ruling ids and
  whether each is read backwards so all start on rail A), ``patch_closed``, ``patch_traced``,
  ``patch_strips`` (edge patches: the flat region between consecutive rulings; -1 for traced);
  ``strip_planarity`` (max distance of each strip's four ruling ends to their plane) /
  ``strip_region_planarity`` (of its faces' vertices), per strip in patch order;
  ``edge_kind`` over ``unique_edges(F)`` (0 flat, 1 ruling, 2 seam, 3 other bent);
  planar polygons (flat regions that are neither edge strips nor touched by a patch):
  ``polygon_region``, ``polygon_loop_ptr`` -> ``loop_vertex_ptr`` -> ``loop_vertices`` (outline loops,
  region on the left), ``polygon_area``, ``polygon_planarity``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, model_validator

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face, vertex
from pipeline.config import StageConfig

NAME = "strips"
DESCRIPTION = "ruling lines and planar-quad strips of the developed mesh (patches for milling)"
INPUTS = ("develop",)

ARTIFACT = ArtifactSchema(
    vertex_fields=(
        vertex("class", "int8", (), "0 flat, 1 hinge, 2 boundary end, 3 seam"),
        vertex("ruling", "float64", (3,), "the develop stage's ruling field, carried over", optional=True),
    ),
    face_fields=(
        face("region", "int64", (), "flat region (faces joined across flat edges)"),
        face("patch", "int64", (), "patch of the face, -1 outside patches"),
        face("strip", "int64", (), "global strip index, -1 outside strips"),
        face("is_strip", "bool", (), "the face lies in a strip"),
    ),
    arrays=(
        array("ruling_ends", "float64", ("k", 2, 3), "end points of each ruling (edge chains first, then traced)"),
        array("ruling_end_vertices", "int64", ("k", 2), "end vertices of edge rulings, -1 for traced ones"),
        array("ruling_traced", "bool", ("k",), "the ruling was traced over the faces"),
        array("ruling_points", "float64", ("p", 3), "ruling polylines (CSR values)"),
        array("ruling_point_ptr", "int64", ("k+1",), "ruling r's points are ruling_points[ptr[r]:ptr[r+1]]"),
        array("ruling_vertices", "int64", ("q",), "vertex chains of edge rulings (CSR values)"),
        array("ruling_ptr", "int64", ("k+1",), "ruling r's chain is ruling_vertices[ptr[r]:ptr[r+1]] (empty if traced)"),
        array("ruling_straightness", "float64", ("k",), "largest distance of the ruling's points to its end-point line"),
        array("ruling_length", "float64", ("k",), "end-to-end length"),
        array("ruling_direction", "float64", ("k", 3), "unit direction from end 0 to end 1"),
        array("ruling_regions", "int64", ("k", 2), "flat regions on either side (-1 for traced)"),
        array("ruling_dihedral", "float64", ("k",), "mean |dihedral| along an edge ruling (0 for traced)"),
        array("ruling_crease", "bool", ("k",), "the ruling folds more than crease_deg"),
        array("patch_rulings", "int64", ("pr",), "ordered ruling ids of each patch (CSR values)"),
        array("patch_reversed", "bool", ("pr",), "the ruling is read backwards so all start on rail A"),
        array("patch_ptr", "int64", ("np+1",), "patch p's rulings are patch_rulings[ptr[p]:ptr[p+1]]"),
        array("patch_strips", "int64", ("s",), "edge patches: flat region between consecutive rulings; -1 traced"),
        array("patch_closed", "bool", ("np",), "the patch closes on itself"),
        array("patch_traced", "bool", ("np",), "the patch is made of traced rulings"),
        array("ruling_end_move", "float64", ("k", 2), "how far planarize moved each ruling end point",
              optional=True),
        array("strip_planarity", "float64", ("s",), "largest distance of a strip's four ruling ends to their plane"),
        array("strip_region_planarity", "float64", ("s",), "the same for the strip's face vertices"),
        array("strip_deviation", "float64", ("s",), "largest distance of a strip's quad from the mesh; strips past "
              "the limit (trace_max_deviation) are taken out after planarize"),
        array("edge_kind", "int8", ("ne",), "per unique edge: 0 flat, 1 ruling, 2 seam, 3 other bent"),
        array("polygon_region", "int64", ("pg",), "flat region of each planar polygon"),
        array("polygon_loop_ptr", "int64", ("pg+1",), "polygon -> its outline loops (CSR)"),
        array("loop_vertex_ptr", "int64", ("lp+1",), "loop -> its vertices (CSR)"),
        array("loop_vertices", "int64", ("lv",), "outline loop vertices, region on the left"),
        array("polygon_area", "float64", ("pg",), "area of each planar polygon"),
        array("polygon_planarity", "float64", ("pg",), "plane-fit error of each planar polygon"),
    ),
    metrics={"patches": "patches (one milling surface each)", "strip_area_share": "area share covered by strips",
             "strip_union_share": "area share the strip quads cover, overlaps counted once"})


class Config(StageConfig):
    dihedral_tol_deg: float | None = Field(None, gt=0, lt=90, description="edges bending less than this are "
                                           "flat (None: a quarter of the bend per edge of a curve of radius half "
                                           "the bounding diagonal, h/R/4, clipped to [0.05°, 5°])")
    straight_tol_deg: float = Field(10.0, gt=0, lt=90, description="two bent edges at a vertex count as an "
                                    "antiparallel pair (a hinge, Lemma 7.1) within this angle")
    crease_deg: float = Field(20.0, gt=0, le=180, description="rulings folding more than this are creases: "
                              "patches (one smooth milling surface each) end there")
    residual_alignment_deg: float | None = Field(None, gt=0, lt=90, description="bent edges in developable "
                                                 "areas that deviate from the develop stage's ruling field by more "
                                                 "than this (at both ends) and bend less than crease_deg are residual "
                                                 "non-developability, treated as flat (their bend is counted in the "
                                                 "strip planarity error); None (default): every bent edge counts. "
                                                 "It raises the strip coverage but the extra patches are twisted: use "
                                                 "it for strips, not for flank milling (docs/decisions.md)")
    residual_energy: float = Field(0.01, ge=0, description="vertices with develop energy up to this are "
                                   "developable for residual_alignment_deg (match cut.epsilon)")
    method: Literal["auto", "edges", "traced", "field"] = Field(
        "auto", description="edges: rulings are chains of bent mesh edges (exact discrete developables); traced: "
        "rulings are traced over the faces (flowed meshes); auto: edges first, then traced rulings where no edge "
        "strip lies; field: edges first (patches of at least 8 h²), then level sets of a ruling-aligned scalar "
        "field per developable region")
    trace_spacing: float | None = Field(None, gt=0, description="distance between traced rulings (mesh units; "
                                        "None: the mean edge length, or trace_spacing_mm)")
    trace_spacing_mm: float | None = Field(None, gt=0, description="distance between traced rulings in mm on the "
                                           "part at diagonal_mm (instead of trace_spacing)")
    diagonal_mm: float | None = Field(200.0, gt=0, description="the part's size for trace_spacing_mm: its bounding-"
                                      "box diagonal in mm, as milling.diagonal_mm (None: the mesh is in mm)")
    trace_straightness: float = Field(0.03, gt=0, lt=1, description="a traced ruling is cut where it leaves its "
                                      "chord by more than this fraction of its length")
    trace_min_length: float | None = Field(None, gt=0, description="shorter traced rulings are dropped (None: "
                                           "2 spacings)")
    trace_max_deviation: float | None = Field(None, gt=0, description="strips stay within this share of the "
                                              "bounding-box diagonal of the mesh (1.5e-3: 0.3 mm at 200 mm, the "
                                              "shipped configs): the tracer checks its strips, and every strip "
                                              "farther after planarize is taken out; None: a quarter of the spacing")
    trace_rail_slope: float = Field(1.5, gt=0, description="traced rulings are trimmed so a rail runs at most "
                                    "this far along the rulings per unit across them (no saw-tooth rails)")
    trace_defect: float = Field(5e-3, ge=0, description="traced rulings stay on faces whose corners have "
                                "|angle defect| <= this (rad), all but trace_seam_corners of them: off the seams. A "
                                "defect counts only where it is 5x the median of its two-ring (the develop stage "
                                "leaves 0 beside a cone; an irregular triangulation's noise is spread evenly)")
    trace_seam_corners: int = Field(1, ge=0, le=2, description="traced rulings may cross faces with up to "
                                    "this many corners above trace_defect (seam vertices): 1 lets rulings run up "
                                    "to a seam curve, never across it (a face with a seam edge has two)")
    trace_max_turn_deg: float = Field(30.0, gt=0, lt=90, description="consecutive traced rulings of a patch "
                                      "turn by at most this (rulings fanning out of a cone turn by the spacing "
                                      "over the distance to its apex)")
    trace_anisotropy: float = Field(1.0, gt=0, le=1, description="traced rulings stay where the face normals "
                                    "lie near a great circle: sqrt(smallest/middle eigenvalue) <= this (1: off, "
                                    "the default)")
    max_strip_twist_deg: float = Field(8.0, gt=0, le=180, description="traced patches are built only from "
                                       "strips that twist by at most this (the angle between the normals at the two "
                                       "ends of each of its rulings, as milling measures it); edge patches are split "
                                       "where one twists more (where residual_alignment_deg made bends flat, only past "
                                       "90°). planarize then makes them planar (twist 0); without planarize use 2 for "
                                       "flank-millable strips")
    edge_alignment_deg: float = Field(2.0, gt=0, le=90, description="auto: an edge patch of at most 3 "
                                      "rulings is kept only if most of its gently bent rulings lie within this of "
                                      "the surface's ruling (the direction along which the normal is constant); "
                                      "otherwise it is traced")
    planar_patches: bool = Field(True, description="auto, traced: the large planar regions (at least 8 h², "
                                 "within h/10 of a plane) get patches of parallel rulings along their largest "
                                 "extent, trace_spacing apart (a plane is developable along any direction), "
                                 "instead of staying planar polygons")
    trace_min_rulings: int = Field(2, ge=2, description="traced patches need at least this many rulings "
                                   "(2: a single planar strip)")
    trace_spine_gap: float = Field(0.5, gt=0, description="no spine (seed curve) starts within this many "
                                   "spacings of an earlier spine, so a spine whose rulings failed does not block "
                                   "its neighbourhood")
    trace_max_spines: int | None = Field(None, ge=1, description="at most this many spines (seed curves) are "
                                         "traced (None: until every uncovered region is smaller than 4 spacing² "
                                         "or lies near a spine)")
    trace_refine_rounds: int = Field(3, ge=0, le=6, description="secant rounds turning each traced ruling "
                                     "until the normal is constant along it (0: follow the one-ring field)")
    trace_end_rulings: int = Field(2, ge=0, le=8, description="each traced patch gets up to this many rulings "
                                   "more beyond each end, one step at a time, where the new strip passes the "
                                   "twist and deviation tests on faces no other patch covers (0: off)")
    field_jump_deg: float = Field(10.0, gt=0, lt=90, description="field: regions end where the smoothed ruling "
                                  "field turns by more than this between neighbouring faces")
    field_smoothing: int = Field(2, ge=0, le=20, description="field: rounds of averaging the field's tensor (shape "
                                 "operator or normal tensor) over each face's neighbours")
    field_source: Literal["shape", "normals", "constant_normal"] = Field(
        "constant_normal", description="field: the ruling field from the smoothed shape operator, from the normal "
        "tensor, or that turned face by face to the ruling along which the normal is constant (as traced)")
    field_patch_min_area: float | None = Field(64.0, gt=0, description="auto: the patches of the field method "
                                               "covering at least this many spacing² are laid first, then rulings "
                                               "are traced elsewhere (None: tracing alone)")
    field_epsilon: float = Field(0.1, gt=0, description="field: weight of |grad s - t|^2 (t the transverse unit "
                                 "direction) against (grad s . r)^2 in the scalar field whose level sets are rulings")
    planarize: bool = Field(True, description="make every strip quad planar (its diagonals meet) by moving "
                            "the ruling end points as little as possible, each by at most planarize_max_move: "
                            "the strips (and the milling surfaces through them) are then exactly developable")
    planarize_max_move: float = Field(1e-3, gt=0, lt=0.1, description="largest move of a ruling end point by "
                                      "planarize, as a fraction of the bounding-box diagonal (1e-3: 0.2 mm at "
                                      "200 mm); quads needing more are left as they are")

    @model_validator(mode="after")
    def _one_spacing(self):
        if self.trace_spacing is not None and self.trace_spacing_mm is not None:
            raise ValueError("give trace_spacing (mesh units) or trace_spacing_mm (mm on the part), not both")
        return self


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.rulings.edge_strips import extract_strips
    from pipeline.geometry.rulings.patches import patches_of, residual_of, strip_deviation_limit, trace_settings_of
    from pipeline.geometry.rulings.strip_tables import strip_tables

    from pipeline.geometry.core.quantities import mm_per_unit

    src = inputs["develop"]
    V, F = np.asarray(src.V), np.asarray(src.F)
    spaced_at = {}
    if config.trace_spacing_mm is not None:       # mm on the part -> mesh units
        config = config.model_copy(update={"trace_spacing": config.trace_spacing_mm / mm_per_unit(V, config.diagonal_mm)})
        spaced_at = {"spacing_diagonal_mm": config.diagonal_mm, "trace_spacing": config.trace_spacing}
    with context.progress(total=2, desc="rulings and strips", unit="step") as bar:
        tol = None if config.dihedral_tol_deg is None else np.radians(config.dihedral_tol_deg)
        d = extract_strips(V, F, tol, np.radians(config.straight_tol_deg), np.radians(config.crease_deg),
                           residual=residual_of(V, src.vertex_fields, config))
        bar.update()
        edge_patches, traced = patches_of(V, F, d, config)
        bar.update()
        bar.set_postfix(rulings=len(d.rulings), patches=len(edge_patches) + (len(traced.patches) if traced else 0))
    t = strip_tables(V, F, d, edge_patches, traced, config.trace_defect, src.vertex_fields.get("ruling"),
                     config.planarize_max_move if config.planarize else None,
                     strip_deviation_limit(V, F, trace_settings_of(config)))
    art = MeshArtifact(V=V, F=F, vertex_fields=t.vertex_fields, face_fields=t.face_fields, arrays=t.arrays,
                       metrics=t.metrics, info={**t.info, "method": config.method, **spaced_at})
    return art


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The mesh with faces coloured by patch (grey: planar polygons / outside patches), rulings in black
    and seam edges in red."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from pipeline.geometry.core.topology import unique_edges
    from pipeline.reports.preview import preview_figure, frame_3d_axes, save_png, shaded_face_colors, view_direction

    V, F, m = artifact.V, artifact.F, artifact.metrics
    patch = np.asarray(artifact.face_fields["patch"])
    rgba = shaded_face_colors(V, F)
    inside = patch >= 0
    if inside.any():
        cmap = matplotlib.colormaps["tab20"]
        base = cmap((patch[inside] % 20) / 19.0)
        light = rgba[inside, :3] / np.array([0.78, 0.80, 0.86])
        rgba[inside, :3] = base[:, :3] * light
    plt, fig = preview_figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    ax.add_collection3d(Poly3DCollection(V[F], facecolors=rgba, edgecolors=(0, 0, 0, 0.05), linewidths=0.1))
    E, _ = unique_edges(F)
    kind = np.asarray(artifact.arrays["edge_kind"])
    seam = V[E[kind == 2]]
    if len(seam):
        ax.add_collection3d(Line3DCollection(seam, colors=[(0.85, 0.1, 0.1, 0.2)], linewidths=0.3))
    P, ptr = np.asarray(artifact.arrays["ruling_points"]), np.asarray(artifact.arrays["ruling_point_ptr"])
    if len(P):   # every ruling polyline (edge chains and traced rulings), lifted off the surface a little
        last = np.zeros(len(P), dtype=bool)
        last[ptr[1:] - 1] = True
        i = np.flatnonzero(~last)
        from pipeline.geometry.core.distance import closest_points_on_mesh
        from pipeline.geometry.core.quantities import face_normals

        seg = np.stack([P[i], P[i + 1]], axis=1)
        _, _, f = closest_points_on_mesh(V, F, seg.mean(axis=1))
        n = face_normals(V, F)[f]
        # drawn on top of the faces: strongly on faces turned to the viewer (of frame_3d_axes), faintly
        # on the others (the far side of a closed surface, the back of an open sheet)
        front = n @ view_direction() > 0
        ax.computed_zorder = False
        for sel, alpha, lw in ((~front, 0.08, 0.4), (front, 0.95, 1.0)):
            if sel.any():
                ax.add_collection3d(Line3DCollection(seg[sel], colors=[(0, 0, 0, alpha)], linewidths=lw, zorder=5))
    frame_3d_axes(ax, V)
    over_faces = "from the field" if artifact.info.get("method") == "field" else "traced"
    ax.set_title(f"strips: {int(m.get('rulings', 0))} rulings ({int(m.get('traced_rulings', 0))} {over_faces}), "
                 f"{int(m.get('strips', 0))} strips in {int(m.get('patches', 0))} patches, "
                 f"{100 * m.get('strip_area_share', 0):.0f} % of area", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
