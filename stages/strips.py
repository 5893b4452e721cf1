"""strips: ruling lines and planar-quad strips of the developed mesh (thesis §7.1, issue 7).

Edges whose |dihedral angle| is at most ``dihedral_tol_deg`` are flat and removed; what is left of a
discrete developable mesh is a set of PQ strips (Definition 7.2) whose bent edges chain through hinge
vertices into ruling lines (Lemmas 7.1–7.2).  A strip is a flat region bounded by exactly two rulings;
a patch is a maximal sequence of strips sharing rulings (the input of the milling stage: one ruled
surface per patch); other flat regions are kept as planar polygons.  Rules in
:mod:`pipeline.geometry.rulings`.

A flowed mesh is only approximately developable: edges across the rulings keep small bends, which
would turn almost every vertex into a "seam" and leave few strips. With the develop stage's ruling
field and energy, bent edges in developable areas (energy ≤ ``residual_energy``) that run more than
``residual_alignment_deg`` off the ruling field and bend less than ``crease_deg`` are *residual*: treated
as flat, so strips span them, and their bend is reported as the strips' planarity error
(metric ``edges_residual`` counts them).

Artifact (a MeshArtifact of the developed mesh, so the milling stage can reach the surface):

* ``vertex_fields``: ``class`` (0 flat, 1 hinge, 2 boundary end, 3 seam), plus ``ruling`` if the
  input had it;
* ``face_fields``: ``region`` (flat region), ``patch`` (-1 outside patches), ``is_strip``;
* ``arrays``: ``ruling_vertices`` / ``ruling_ptr`` (CSR of the ruling chains, vertex indices),
  ``ruling_straightness``, ``ruling_length``, ``ruling_direction`` (k,3 unit, first to last chain
  vertex), ``ruling_regions`` (k,2), ``ruling_dihedral``, ``ruling_crease``;
  ``patch_rulings`` / ``patch_reversed`` / ``patch_ptr`` (CSR over patches: ordered ruling ids and
  whether each chain is read backwards so that all start on rail A), ``patch_closed``,
  ``patch_strips`` (the flat region between consecutive rulings; patch p's strips start at
  ``patch_ptr[p] - p``);
  ``strip_planarity`` / ``strip_region_planarity`` (per strip, in patch order);
  ``edge_kind`` over ``unique_edges(F)`` (0 flat, 1 ruling, 2 seam, 3 other bent);
  planar polygons (flat regions that are not strips): ``polygon_region``, ``polygon_loop_ptr`` ->
  ``loop_vertex_ptr`` -> ``loop_vertices`` (outline loops, region on the left), ``polygon_area``,
  ``polygon_planarity``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from pydantic import Field

from pipeline.artifacts import MeshArtifact
from pipeline.config import StageConfig

NAME = "strips"
DESCRIPTION = "ruling lines and planar-quad strips of the developed mesh (patches for milling)"
INPUTS = ("develop",)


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


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.quantities import face_areas
    from pipeline.geometry.rulings import extract_strips, residual_bends

    src = inputs["develop"]
    V, F = np.asarray(src.V), np.asarray(src.F)
    t0 = time.perf_counter()
    with context.progress(total=1, desc="rulings and strips", unit="mesh") as bar:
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
        bar.set_postfix(rulings=len(d.rulings), patches=len(d.patches))
    k = len(d.rulings)
    ruling_ptr = np.zeros(k + 1, dtype=np.int64)
    ruling_ptr[1:] = np.cumsum([len(c) for c in d.rulings])
    ruling_vertices = np.concatenate(d.rulings).astype(np.int64) if k else np.zeros(0, np.int64)
    patch_ptr = np.zeros(len(d.patches) + 1, dtype=np.int64)
    patch_ptr[1:] = np.cumsum([len(p["rulings"]) for p in d.patches])
    cat = lambda key, dt: (np.concatenate([np.asarray(p[key], dt) for p in d.patches]) if d.patches
                           else np.zeros(0, dt))
    length = d.ruling_length
    direction = (np.array([V[c[-1]] - V[c[0]] for c in d.rulings]).reshape(k, 3)
                 / np.maximum(length, 1e-300).reshape(k, 1))
    rel = d.ruling_straightness / np.maximum(length, 1e-300) if k else np.zeros(0)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    s = d.stats
    metrics = {
        **{key: float(val) for key, val in s.items()},
        "planarity_error_max": float(d.strip_planarity.max()) if len(d.strip_planarity) else 0.0,
        "planarity_error_over_diag": float(d.strip_planarity.max()) / diag if len(d.strip_planarity) else 0.0,
        "region_planarity_error_max": float(d.strip_region_planarity.max()) if len(d.strip_region_planarity) else 0.0,
        "straightness_error_max": float(d.ruling_straightness.max()) if k else 0.0,
        "straightness_error_rel_max": float(rel.max()) if k else 0.0,
        "ruling_length_mean": float(length.mean()) if k else 0.0,
        "area": float(face_areas(V, F).sum()),
        "seconds": time.perf_counter() - t0,
    }
    vfields = {"class": d.vertex_class.astype(np.int8)}
    if "ruling" in src.vertex_fields:
        field = np.asarray(src.vertex_fields["ruling"], float)
        vfields["ruling"] = field
        # agreement of the traced rulings with the develop stage's per-vertex ruling field at their
        # interior (hinge) vertices: angle between the lines, in degrees
        inner = [(np.repeat(r, len(c) - 2), c[1:-1]) for r, c in enumerate(d.rulings) if len(c) > 2]
        if inner:
            rid = np.concatenate([a for a, _ in inner])
            vid = np.concatenate([b for _, b in inner])
            f = field[vid] / np.maximum(np.linalg.norm(field[vid], axis=1, keepdims=True), 1e-300)
            ang = np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", f, direction[rid])), 0, 1)))
            metrics["ruling_field_angle_mean_deg"] = float(ang.mean())
            metrics["ruling_field_angle_p90_deg"] = float(np.percentile(ang, 90))
    arrays = {
        "ruling_vertices": ruling_vertices, "ruling_ptr": ruling_ptr,
        "ruling_straightness": d.ruling_straightness.astype(float), "ruling_length": length.astype(float),
        "ruling_regions": d.ruling_regions, "ruling_direction": direction, "ruling_dihedral": d.ruling_dihedral.astype(float),
        "ruling_crease": d.ruling_crease.astype(bool),
        "patch_rulings": cat("rulings", np.int64), "patch_reversed": cat("reversed", bool), "patch_ptr": patch_ptr,
        "patch_strips": cat("strips", np.int64),
        "patch_closed": np.array([p["closed"] for p in d.patches], dtype=bool),
        "strip_planarity": d.strip_planarity.astype(float), "strip_region_planarity": d.strip_region_planarity.astype(float),
        "edge_kind": d.edge_kind,
    }
    # planar polygons: every flat region that is not a strip, with its outline loops (CSR: region ->
    # loops -> vertices), area and the max distance of its vertices to its least-squares plane
    from pipeline.geometry.rulings import plane_fit_error, region_outlines

    nreg = len(d.region_is_strip)
    outlines = region_outlines(F, d.face_region, nreg)
    by_region = np.argsort(d.face_region, kind="stable")
    cuts = np.searchsorted(d.face_region[by_region], np.arange(nreg + 1))
    faces_of = [by_region[cuts[r]:cuts[r + 1]] for r in range(nreg)]
    polys = np.flatnonzero(~d.region_is_strip)
    loops = [lp for r in polys for lp in outlines[r]]
    areas = face_areas(V, F)
    arrays_poly = {
        "polygon_region": polys.astype(np.int64),
        "polygon_loop_ptr": np.concatenate([[0], np.cumsum([len(outlines[r]) for r in polys])]).astype(np.int64),
        "loop_vertex_ptr": np.concatenate([[0], np.cumsum([len(lp) for lp in loops])]).astype(np.int64),
        "loop_vertices": np.concatenate(loops).astype(np.int64) if loops else np.zeros(0, np.int64),
        "polygon_area": np.bincount(d.face_region, weights=areas, minlength=nreg)[polys],
        "polygon_planarity": np.array([plane_fit_error(V[np.unique(F[faces_of[r]])]) for r in polys]),
    }
    metrics["planar_polygon_area_share"] = float(arrays_poly["polygon_area"].sum() / max(areas.sum(), 1e-300))
    metrics["planar_polygon_planarity_max"] = float(arrays_poly["polygon_planarity"].max()) if len(polys) else 0.0
    arrays.update(arrays_poly)
    metrics["seconds"] = time.perf_counter() - t0
    ffields = {"region": d.face_region.astype(np.int64), "patch": d.face_patch,
               "is_strip": d.region_is_strip[d.face_region]}
    info = {"dihedral_tol_deg": float(np.degrees(d.dihedral_tol)), "vertex_classes": ["flat", "hinge", "end", "seam"],
            "edge_kinds": ["flat", "ruling", "seam", "other bent"]}
    return MeshArtifact(V=V, F=F, vertex_fields=vfields, face_fields=ffields, arrays=arrays, metrics=metrics, info=info)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The mesh with faces coloured by patch (grey: planar polygons / outside patches), rulings in black
    and seam edges in red."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from pipeline.geometry.mesh import unique_edges
    from pipeline.report import _figure, frame_3d_axes, save_png, shaded_face_colors

    V, F, m = artifact.V, artifact.F, artifact.metrics
    patch = np.asarray(artifact.face_fields["patch"])
    rgba = shaded_face_colors(V, F)
    inside = patch >= 0
    if inside.any():
        cmap = matplotlib.colormaps["tab20"]
        base = cmap((patch[inside] % 20) / 19.0)
        light = rgba[inside, :3] / np.array([0.78, 0.80, 0.86])
        rgba[inside, :3] = base[:, :3] * light
    plt, fig = _figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    ax.add_collection3d(Poly3DCollection(V[F], facecolors=rgba, edgecolors=(0, 0, 0, 0.05), linewidths=0.1))
    E, _ = unique_edges(F)
    kind = np.asarray(artifact.arrays["edge_kind"])
    for kd, color, lw in ((1, (0, 0, 0, 0.95), 0.9), (2, (0.85, 0.1, 0.1, 0.45), 0.4)):
        seg = V[E[kind == kd]]
        if len(seg):
            ax.add_collection3d(Line3DCollection(seg, colors=[color], linewidths=lw))
    frame_3d_axes(ax, V)
    ax.set_title(f"strips: {int(m.get('rulings', 0))} rulings, {int(m.get('strips', 0))} strips in "
                 f"{int(m.get('patches', 0))} patches, {100 * m.get('strip_area_share', 0):.0f} % of area",
                 fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
