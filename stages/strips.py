"""strips: ruling lines and planar-quad strips of the developed mesh (thesis §7.1, issue 7).

Edges whose |dihedral angle| is at most ``dihedral_tol_deg`` are flat and removed; what is left of a
discrete developable mesh is a set of PQ strips (Definition 7.2) whose bent edges chain through hinge
vertices into ruling lines (Lemmas 7.1–7.2).  A strip is a flat region bounded by exactly two rulings;
a patch is a maximal sequence of strips sharing rulings (the input of the milling stage: one ruled
surface per patch); other flat regions are kept as planar polygons.  Rules in
:mod:`pipeline.geometry.rulings.edge_strips`.  An edge patch is split where one of its strips folds over.

A flowed mesh is developable only up to the flow's tolerance: about half of its flat vertices are
bent stars rather than hinges, so bent edges rarely chain into rulings (edge strips cover ~5 % of
the developed spot).  With ``method: auto`` (default) rulings are then *traced* over the faces where
no edge strip lies (:mod:`pipeline.geometry.rulings.tracing`, :mod:`pipeline.geometry.rulings.traced_strips`):
straightest geodesics turned until the normal is constant along them, seeded along transverse
spines, cut to their straight parts, turned towards planar strips; a traced patch only holds strips
that twist less than ``max_strip_twist_deg``.
``method: edges`` is the edge extraction alone, ``traced`` the tracing alone.

The older alternative for flowed meshes: with the develop stage's ruling field and energy, bent edges
in developable areas (energy ≤ ``residual_energy``) that run more than ``residual_alignment_deg`` off
the ruling field and bend less than ``crease_deg`` are *residual*: treated as flat, so edge strips
span them, and their bend is reported as the strips' planarity error (metric ``edges_residual``).

Artifact (a MeshArtifact of the developed mesh, so the milling stage can reach the surface):

* ``vertex_fields``: ``class`` (0 flat, 1 hinge, 2 boundary end, 3 seam), plus ``ruling`` if the
  input had it;
* ``face_fields``: ``region`` (flat region), ``patch`` (-1 outside patches), ``strip`` (global strip
  index: patch p's strips are ``patch_ptr[p] - p + j``; -1 outside), ``is_strip``;
* ``arrays``, per ruling (edge chains first, then the traced rulings): ``ruling_ends`` (k,2,3),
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

import dataclasses
import time
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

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
        array("strip_planarity", "float64", ("s",), "largest distance of a strip's four ruling ends to their plane"),
        array("strip_region_planarity", "float64", ("s",), "the same for the strip's face vertices"),
        array("edge_kind", "int8", ("ne",), "per unique edge: 0 flat, 1 ruling, 2 seam, 3 other bent"),
        array("polygon_region", "int64", ("pg",), "flat region of each planar polygon"),
        array("polygon_loop_ptr", "int64", ("pg+1",), "polygon -> its outline loops (CSR)"),
        array("loop_vertex_ptr", "int64", ("lp+1",), "loop -> its vertices (CSR)"),
        array("loop_vertices", "int64", ("lv",), "outline loop vertices, region on the left"),
        array("polygon_area", "float64", ("pg",), "area of each planar polygon"),
        array("polygon_planarity", "float64", ("pg",), "plane-fit error of each planar polygon"),
    ),
    metrics={"patches": "patches (one milling surface each)", "strip_area_share": "area share covered by strips"})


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
                                                 "25 raises coverage (5 % -> 25 % on the default spot) but the extra "
                                                 "patches are twisted (mean twist 0.3° -> 7°): use it for strips, not "
                                                 "for flank milling")
    residual_energy: float = Field(0.01, ge=0, description="vertices with develop energy up to this are "
                                   "developable for residual_alignment_deg (match cut.epsilon)")
    method: Literal["auto", "edges", "traced"] = Field("auto", description="edges: rulings are chains of bent "
                                                       "mesh edges (exact discrete developables); traced: rulings "
                                                       "are traced over the faces (flowed meshes); auto: edges first, "
                                                       "then traced rulings where no edge strip lies")
    trace_spacing: float | None = Field(None, gt=0, description="distance between traced rulings (mesh units; "
                                        "None: the mean edge length)")
    trace_straightness: float = Field(0.03, gt=0, lt=1, description="a traced ruling is cut where it leaves its "
                                      "chord by more than this fraction of its length")
    trace_min_length: float | None = Field(None, gt=0, description="shorter traced rulings are dropped (None: "
                                           "2 spacings)")
    trace_rail_slope: float = Field(1.5, gt=0, description="traced rulings are trimmed so a rail runs at most "
                                    "this far along the rulings per unit across them (no saw-tooth rails)")
    trace_defect: float = Field(5e-3, ge=0, description="traced rulings stay on faces whose corners all have "
                                "|angle defect| <= this (rad): off the seams (the develop snap leaves 0 there; an "
                                "irregular triangulation of an exact developable keeps ~1e-3 of noise)")
    trace_anisotropy: float = Field(1.0, gt=0, le=1, description="traced rulings stay where the face normals "
                                    "lie near a great circle: sqrt(smallest/middle eigenvalue) <= this (1: off; "
                                    "the ratio stays O(1) on irregular meshes of exact developables)")
    max_strip_twist_deg: float = Field(2.0, gt=0, le=180, description="traced patches are built only from "
                                       "strips whose normals at their corners differ by at most this (ruling "
                                       "ends nearly coplanar: developable, flank-millable); edge patches are "
                                       "split only where a strip folds over (over 90°)")
    edge_alignment_deg: float = Field(2.0, gt=0, le=90, description="auto: an edge patch of at most 3 "
                                      "rulings is kept only if most of its gently bent rulings lie within this of "
                                      "the surface's ruling (the direction along which the normal is constant); "
                                      "otherwise it is traced")
    trace_min_rulings: int = Field(2, ge=2, description="traced patches need at least this many rulings "
                                   "(2: a single planar strip)")
    trace_max_spines: int = Field(400, ge=1, description="at most this many spines (seed curves) are traced")
    trace_refine_rounds: int = Field(3, ge=0, le=6, description="secant rounds turning each traced ruling "
                                     "until the normal is constant along it (0: follow the one-ring field)")


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.rulings.edge_strips import extract_strips, residual_bends

    src = inputs["develop"]
    V, F = np.asarray(src.V), np.asarray(src.F)
    t0 = time.perf_counter()
    with context.progress(total=2, desc="rulings and strips", unit="step") as bar:
        tol = None if config.dihedral_tol_deg is None else np.radians(config.dihedral_tol_deg)
        residual = None
        fields = src.vertex_fields
        if config.residual_alignment_deg is not None and "ruling" in fields and "energy" in fields:
            ruling, energy = np.asarray(fields["ruling"], float), np.asarray(fields["energy"], float)
            residual = lambda E, phi, bent: residual_bends(  # noqa: E731
                V, E, phi, bent, ruling, energy, np.radians(config.residual_alignment_deg),
                config.residual_energy, np.radians(config.crease_deg))
        d = extract_strips(V, F, tol, np.radians(config.straight_tol_deg), np.radians(config.crease_deg),
                           residual=residual)
        bar.update()
        # an edge patch is split where a strip folds over (no surface spans it); a strip that merely
        # twists stays, so the milling stage reports its twist and overcut
        edge_patches = _split_twisted(V, d, d.patches, np.radians(90.0)) if config.method != "traced" else []
        if config.method == "auto" and edge_patches:
            edge_patches = _aligned_patches(V, F, d, edge_patches, np.radians(config.edge_alignment_deg))
        traced = _traced(V, F, d, edge_patches, config) if config.method != "edges" else None
        bar.update()
        bar.set_postfix(rulings=len(d.rulings), patches=len(edge_patches) + (len(traced.patches) if traced else 0))
    art = _artifact(V, F, src, d, edge_patches, traced, config)
    art.metrics["seconds"] = time.perf_counter() - t0
    return art


def _split_twisted(V, d, patches: list, max_twist: float) -> list:
    """Edge patches split at every strip whose corner normals differ by more than ``max_twist``
    (:func:`~pipeline.geometry.rulings.traced_strips.strip_normal_angle`; π where the rulings cross or a corner
    is reflex).  The strips of an exact discrete developable are planar and never split."""
    from pipeline.geometry.rulings.traced_strips import strip_normal_angle
    from pipeline.geometry.rulings.edge_strips import patch_rails

    out = []
    for pa in patches:
        A, B = patch_rails(V, d, pa)
        bad = strip_normal_angle(A, B)[:len(A) - 1] > max_twist
        if not bad.any():
            out.append(pa)
            continue
        cut = np.concatenate([[-1], np.flatnonzero(bad), [len(A) - 1]])
        for a, b in zip(cut[:-1], cut[1:]):      # rulings a+1 .. b with strips between them
            if b - a >= 2:
                out.append({"rulings": pa["rulings"][a + 1:b + 1], "reversed": pa["reversed"][a + 1:b + 1],
                            "strips": pa["strips"][a + 1:b], "closed": False})
    return out


def _aligned_patches(V, F, d, patches: list, tol: float) -> list:
    """The edge patches, less the short ones whose rulings are mostly not rulings of the surface.

    A chain is a surface ruling when the constant-normal geodesic through its middle
    (:func:`~pipeline.geometry.rulings.tracing.constant_normal_rulings`) turns less than ``tol`` away
    from it; chains bending over 10° (folds) are not tested.  On an irregular triangulation short
    chains of bent edges line up by chance; those patches are left to the traced rulings."""
    from pipeline.geometry.rulings import tracing as RT
    from pipeline.geometry.parameterization.cutgraph import edge_index
    from pipeline.geometry.core.topology import edge_faces, unique_edges

    # only gentle chains are tested: along a chain that bends by more than 10° (a fold) the normal
    # jumps across, and the constant-normal test says nothing
    used = sorted({r for pa in patches for r in pa["rulings"] if d.ruling_dihedral[r] < np.radians(10.0)})
    if not used:
        return patches
    E, fe = unique_edges(F)
    ef = edge_faces(F, (E, fe))
    # the middle edge of each chain, a face beside it, and the chain's end-to-end heading
    mid = [(d.rulings[r][(len(d.rulings[r]) - 1) // 2], d.rulings[r][(len(d.rulings[r]) - 1) // 2 + 1]) for r in used]
    a, b = np.array(mid, dtype=np.int64).T
    e = edge_index(E, int(F.max()) + 1, a, b)
    faces = np.where(ef[e, 0] >= 0, ef[e, 0], ef[e, 1])
    # just inside the face (a geodesic started on the edge itself would zig-zag along it)
    on_edge = (F[faces] == a[:, None]) | (F[faces] == b[:, None])
    bary = np.where(on_edge, 0.45, 0.1)
    heading = np.array([V[d.rulings[r][-1]] - V[d.rulings[r][0]] for r in used])
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-300)
    frame = RT.MeshFrame.of(V, F)
    N = frame.N[faces]
    heading -= np.einsum("ij,ij->i", heading, N)[:, None] * N
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-300)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    _, _, delta = RT.constant_normal_rulings(frame, faces, bary, heading,
                                             np.ones(len(F), dtype=bool), diag, final=False)
    aligned = dict(zip(used, np.abs(delta) <= tol))
    # a short patch (at most 3 rulings: what chance alignments make) goes when most of its tested
    # rulings are not surface rulings; longer patches stay (on a coarse exact mesh a nearly flat chain
    # has too little bend for the test to be sure either way)
    keep = []
    for pa in patches:
        tested = [aligned[r] for r in pa["rulings"] if r in aligned]
        if len(pa["rulings"]) > 3 or not tested or np.mean(tested) >= 0.5:
            keep.append(pa)
    return keep


def _traced(V, F, d, edge_patches, config: Config):
    """Patches of rulings traced over the faces (:mod:`pipeline.geometry.rulings.traced_strips`) on the curved,
    developable faces that no edge strip covers and no large planar region holds."""
    from pipeline.geometry.rulings import tracing as RT
    from pipeline.geometry.core.quantities import angle_defect, face_areas
    from pipeline.geometry.rulings.edge_strips import plane_fit_error
    from pipeline.geometry.rulings.traced_strips import trace_patches

    E = F[:, [0, 1]]
    h = float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())
    spacing = config.trace_spacing or h
    field = RT.face_ruling_field(V, F, smoothing=1)
    K = angle_defect(V, F)
    allowed = RT.curved_developable_faces(F, field, K, 0.5 * d.dihedral_tol, config.trace_anisotropy,
                                          config.trace_defect)
    in_edge_patch = np.zeros(len(F), dtype=bool)
    for pa in edge_patches:
        in_edge_patch |= np.isin(d.face_region, pa["strips"])
    # large planar regions (at least 8 h² and a plane within h/10) stay planar polygons; the small
    # coplanar groups of a flowed mesh (two to a few dozen faces) are part of its curved pieces
    planar = np.zeros(len(d.region_is_strip), dtype=bool)
    by_region = np.argsort(d.face_region, kind="stable")
    cuts = np.searchsorted(d.face_region[by_region], np.arange(len(planar) + 1))
    big = np.bincount(d.face_region, weights=face_areas(V, F), minlength=len(planar)) >= 8 * h * h
    for r in np.flatnonzero(big):      # per large flat region: is it a plane? (a loop over regions)
        planar[r] = plane_fit_error(V[np.unique(F[by_region[cuts[r]:cuts[r + 1]]])]) <= 0.1 * h
    allowed &= ~in_edge_patch & ~planar[d.face_region]
    res = trace_patches(V, F, allowed, field, spacing, rail_slope=config.trace_rail_slope,
                           min_length=config.trace_min_length, straightness_rel=config.trace_straightness,
                           refine_rounds=config.trace_refine_rounds, min_rulings=config.trace_min_rulings,
                           max_spines=config.trace_max_spines,
                           max_strip_twist=np.radians(config.max_strip_twist_deg))
    res.stats["allowed_faces"] = int(allowed.sum())
    return dataclasses.replace(res, allowed=allowed, defect=K)


def _artifact(V, F, src, d, edge_patches, traced, config: Config) -> MeshArtifact:
    """Assemble the strips artifact (module docstring) from the edge extraction and the traced patches."""
    from pipeline.geometry.core.quantities import face_areas
    from pipeline.geometry.rulings.edge_strips import plane_fit_error, region_outlines

    areas = face_areas(V, F)
    total = max(float(areas.sum()), 1e-300)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    ke = len(d.rulings)
    # every ruling as a polyline: the edge chains, then the traced rulings of every traced patch
    tp = traced.patches if traced is not None else []
    polylines = [V[c] for c in d.rulings] + [q for p in tp for q in p.polylines]
    k = len(polylines)
    end_vertices = np.full((k, 2), -1, dtype=np.int64)
    end_vertices[:ke] = [(c[0], c[-1]) for c in d.rulings] if ke else np.zeros((0, 2), np.int64)
    ends = np.array([[q[0], q[-1]] for q in polylines]).reshape(k, 2, 3)
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    direction = (ends[:, 1] - ends[:, 0]) / np.maximum(length, 1e-300)[:, None]
    straight = np.concatenate([d.ruling_straightness, np.concatenate([p.straightness for p in tp]) if tp
                               else np.zeros(0)])
    point_ptr = np.concatenate([[0], np.cumsum([len(q) for q in polylines])]).astype(np.int64)

    # patches: edge patches first (ordered edge rulings, strips = flat regions), then traced ones
    p_rulings, p_rev, p_strips, p_closed, p_traced, s_plan, s_reg_plan = [], [], [], [], [], [], []
    face_patch = np.full(len(F), -1, dtype=np.int64)
    face_strip = np.full(len(F), -1, dtype=np.int64)
    strip0 = 0
    for pi, pa in enumerate(edge_patches):
        p_rulings.append(np.asarray(pa["rulings"], np.int64))
        p_rev.append(np.asarray(pa["reversed"], bool))
        p_strips.append(np.asarray(pa["strips"], np.int64))
        p_closed.append(pa["closed"])
        p_traced.append(False)
        for j, r in enumerate(pa["strips"]):
            sel = d.face_region == r
            face_patch[sel], face_strip[sel] = pi, strip0 + j
        strip0 += len(pa["strips"])
        for j, r in enumerate(pa["strips"]):
            quad = [ends[x, ::-1] if fl else ends[x] for x, fl in zip(pa["rulings"][j:j + 2], pa["reversed"][j:j + 2])]
            s_plan.append(plane_fit_error(np.vstack(quad)))
            s_reg_plan.append(plane_fit_error(V[np.unique(F[d.face_region == r])]))
    r0 = ke
    for q, p in enumerate(tp):
        pi = len(edge_patches) + q
        n = len(p.A)
        p_rulings.append(np.arange(r0, r0 + n))
        r0 += n
        p_rev.append(np.zeros(n, bool))
        p_strips.append(np.full(n - 1, -1, np.int64))
        p_closed.append(bool(p.closed))
        p_traced.append(True)
        mine = traced.face_patch == q
        face_patch[mine] = pi
        face_strip[mine] = strip0 + traced.face_strip[mine]
        for j in range(n - 1):
            s_plan.append(plane_fit_error(np.array([p.A[j], p.B[j], p.A[j + 1], p.B[j + 1]])))
            fs = np.flatnonzero(mine & (traced.face_strip == j))
            s_reg_plan.append(plane_fit_error(V[np.unique(F[fs])]) if len(fs) else 0.0)
        strip0 += n - 1
    cat = lambda xs, dt: np.concatenate(xs).astype(dt) if xs else np.zeros(0, dt)  # noqa: E731
    patch_ptr = np.concatenate([[0], np.cumsum([len(x) for x in p_rulings])]).astype(np.int64)
    s_plan, s_reg_plan = np.asarray(s_plan, float), np.asarray(s_reg_plan, float)

    k_t = k - ke
    rel = straight / np.maximum(length, 1e-300) if k else np.zeros(0)
    strip_area = float(areas[face_strip >= 0].sum())
    metrics = {key: float(val) for key, val in d.stats.items()}
    metrics.update({
        "rulings": k, "edge_rulings": ke, "traced_rulings": k_t,
        "patches": len(p_rulings), "edge_patches": len(edge_patches), "traced_patches": len(tp),
        "strips": int(strip0), "traced_strips": int(sum(len(p.A) - 1 for p in tp)),
        "strip_area_share": strip_area / total, "patch_area_share": float(areas[face_patch >= 0].sum()) / total,
        "traced_area_share": float(areas[np.isin(face_patch, np.flatnonzero(p_traced))].sum()) / total,
        "planarity_error_max": float(s_plan.max()) if len(s_plan) else 0.0,
        "planarity_error_over_diag": float(s_plan.max()) / diag if len(s_plan) else 0.0,
        "region_planarity_error_max": float(s_reg_plan.max()) if len(s_reg_plan) else 0.0,
        "straightness_error_max": float(straight.max()) if k else 0.0,
        "straightness_error_rel_max": float(rel.max()) if k else 0.0,
        "ruling_length_mean": float(length.mean()) if k else 0.0,
        "area": total,
    })
    if traced is not None:
        off_seam = (np.abs(traced.defect) <= config.trace_defect)[F].all(axis=1)
        dev_area = max(float(areas[off_seam].sum()), 1e-300)
        metrics["developable_area_share"] = dev_area / total
        metrics["developable_area_covered"] = float(areas[off_seam & (face_strip >= 0)].sum()) / dev_area
        metrics["traced_allowed_area_share"] = float(areas[traced.allowed].sum()) / total
        metrics["traced_spines"] = traced.stats["spines"]
        if k_t:
            metrics["traced_straightness_rel_max"] = float(rel[ke:].max())
            metrics["traced_ruling_length_mean"] = float(length[ke:].mean())
    vfields = {"class": d.vertex_class.astype(np.int8)}
    if "ruling" in src.vertex_fields:
        field = np.asarray(src.vertex_fields["ruling"], float)
        vfields["ruling"] = field
        # agreement of the edge rulings with the develop stage's per-vertex ruling field at their
        # interior (hinge) vertices: angle between the lines, in degrees
        inner = [(np.repeat(r, len(c) - 2), c[1:-1]) for r, c in enumerate(d.rulings) if len(c) > 2]
        if inner:
            rid = np.concatenate([a for a, _ in inner])
            vid = np.concatenate([b for _, b in inner])
            f = field[vid] / np.maximum(np.linalg.norm(field[vid], axis=1, keepdims=True), 1e-300)
            ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", f, direction[rid])), 0, 1)))
            metrics["ruling_field_angle_mean_deg"] = float(ang.mean())
            metrics["ruling_field_angle_p90_deg"] = float(np.percentile(ang, 90))
    ruling_ptr = np.zeros(k + 1, dtype=np.int64)
    ruling_ptr[1:ke + 1] = np.cumsum([len(c) for c in d.rulings])
    ruling_ptr[ke + 1:] = ruling_ptr[ke]
    regions = np.full((k, 2), -1, dtype=np.int64)
    regions[:ke] = d.ruling_regions
    dihedral = np.zeros(k)
    dihedral[:ke] = d.ruling_dihedral
    crease = np.zeros(k, dtype=bool)
    crease[:ke] = d.ruling_crease
    arrays = {
        "ruling_vertices": cat(list(d.rulings), np.int64), "ruling_ptr": ruling_ptr,
        "ruling_points": np.concatenate(polylines) if k else np.zeros((0, 3)), "ruling_point_ptr": point_ptr,
        "ruling_ends": ends, "ruling_end_vertices": end_vertices, "ruling_traced": np.arange(k) >= ke,
        "ruling_straightness": straight.astype(float), "ruling_length": length.astype(float),
        "ruling_regions": regions, "ruling_direction": direction, "ruling_dihedral": dihedral,
        "ruling_crease": crease,
        "patch_rulings": cat(p_rulings, np.int64), "patch_reversed": cat(p_rev, bool), "patch_ptr": patch_ptr,
        "patch_strips": cat(p_strips, np.int64), "patch_closed": np.asarray(p_closed, dtype=bool),
        "patch_traced": np.asarray(p_traced, dtype=bool),
        "strip_planarity": s_plan, "strip_region_planarity": s_reg_plan,
        "edge_kind": d.edge_kind,
    }
    # planar polygons: every flat region that is not an edge strip and holds no traced strip, with its
    # outline loops (CSR: region -> loops -> vertices), area and plane-fit error
    nreg = len(d.region_is_strip)
    outlines = region_outlines(F, d.face_region, nreg)
    by_region = np.argsort(d.face_region, kind="stable")
    cuts = np.searchsorted(d.face_region[by_region], np.arange(nreg + 1))
    faces_of = [by_region[cuts[r]:cuts[r + 1]] for r in range(nreg)]
    touched = np.zeros(nreg, dtype=bool)
    touched[d.face_region[face_patch >= 0]] = True
    polys = np.flatnonzero(~d.region_is_strip & ~touched)
    loops = [lp for r in polys for lp in outlines[r]]
    arrays_poly = {
        "polygon_region": polys.astype(np.int64),
        "polygon_loop_ptr": np.concatenate([[0], np.cumsum([len(outlines[r]) for r in polys])]).astype(np.int64),
        "loop_vertex_ptr": np.concatenate([[0], np.cumsum([len(lp) for lp in loops])]).astype(np.int64),
        "loop_vertices": np.concatenate(loops).astype(np.int64) if loops else np.zeros(0, np.int64),
        "polygon_area": np.bincount(d.face_region, weights=areas, minlength=nreg)[polys],
        "polygon_planarity": np.array([plane_fit_error(V[np.unique(F[faces_of[r]])]) for r in polys]),
    }
    metrics["planar_polygons"] = len(polys)
    metrics["planar_polygon_area_share"] = float(arrays_poly["polygon_area"].sum() / total)
    metrics["planar_polygon_planarity_max"] = float(arrays_poly["polygon_planarity"].max()) if len(polys) else 0.0
    arrays.update(arrays_poly)
    ffields = {"region": d.face_region.astype(np.int64), "patch": face_patch, "strip": face_strip,
               "is_strip": face_strip >= 0}
    info = {"dihedral_tol_deg": float(np.degrees(d.dihedral_tol)), "vertex_classes": ["flat", "hinge", "end", "seam"],
            "edge_kinds": ["flat", "ruling", "seam", "other bent"], "method": config.method}
    if traced is not None:
        info["traced"] = {key: int(v) for key, v in traced.stats.items()}
    return MeshArtifact(V=V, F=F, vertex_fields=vfields, face_fields=ffields, arrays=arrays, metrics=metrics, info=info)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The mesh with faces coloured by patch (grey: planar polygons / outside patches), rulings in black
    and seam edges in red."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from pipeline.geometry.core.topology import unique_edges
    from pipeline.reports.preview import preview_figure, frame_3d_axes, save_png, shaded_face_colors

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
        # drawn on top of the faces, so only those on faces turned to the viewer
        el, az = np.radians(ax.elev), np.radians(ax.azim)
        eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        front = n @ eye > 0
        ax.computed_zorder = False
        ax.add_collection3d(Line3DCollection(seg[front], colors=[(0, 0, 0, 0.95)], linewidths=1.0, zorder=5))
    frame_3d_axes(ax, V)
    ax.set_title(f"strips: {int(m.get('rulings', 0))} rulings ({int(m.get('traced_rulings', 0))} traced), "
                 f"{int(m.get('strips', 0))} strips in {int(m.get('patches', 0))} patches, "
                 f"{100 * m.get('strip_area_share', 0):.0f} % of area", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
