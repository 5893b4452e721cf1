"""milling: one ruled B-spline surface per strip patch, STEP/IGES, and a flank-milling toolpath.

Per patch of the strips stage (an ordered list of rulings, read as their end points), both rails are
interpolated by B-splines at ONE shared parameter list (mid-curve chord length), so the surface's
straight v-iso-lines at those parameters are the rulings (:mod:`pipeline.fabrication.ruled_surface`).
Rails are cubic for edge patches unless that twists more than linear rails; traced patches keep
linear rails (their planar-quad strips: the discrete developable itself).  Faces are sewn into a
shell, checked with ``BRepCheck_Analyzer``, written to ``surfaces.step`` (AP214, mm) and
``surfaces.iges`` and the STEP file is read back and inspected (:mod:`pipeline.fabrication.occ_export`).
A swarf (flank) cutter of radius r runs along each patch: per position the axis is the ruling, the
tip sits on rail A pushed back by the extension and offset by r along the tool-side normal.  Local
gouges (concave curvature radius of the surface across the rulings below r) and global ones (sample
points of the mesh faces outside the patch — centroid and near each corner — inside the cutter
cylinder) are flagged per position; the toolpath goes to ``toolpath.csv`` and ``toolpath.apt``
(formats in :mod:`pipeline.fabrication.toolpath`; unverified for any machine).

Units: the mesh is scaled so that its bounding-box diagonal is ``diagonal_mm`` (or taken as mm when
that is None); every length metric ending in ``_mm`` is at that scale.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, face
from pipeline.config import StageConfig

NAME = "milling"
DESCRIPTION = "ruled B-spline surfaces per strip patch (STEP/IGES) and a flank-milling CL toolpath"
INPUTS = ("strips",)

ARTIFACT = ArtifactSchema(
    face_fields=(face("patch", "int64", (), "the strips stage's patch of each face, -1 outside"),),
    arrays=(
        array("cl_tip_mm", "float64", ("t", 3), "tool tip of each tool position (mm)"),
        array("cl_axis", "float64", ("t", 3), "unit tool axis, tip to spindle"),
        array("cl_patch", "int64", ("t",), "patch of the tool position"),
        array("cl_ruling", "int64", ("t",), "ruling index within the patch"),
        array("cl_u", "float64", ("t",), "surface parameter along the rails"),
        array("cl_twist_deg", "float64", ("t",), "twist of the surface along the ruling there"),
        array("cl_overcut_mm", "float64", ("t",), "largest overcut of the cutter there (mm)"),
        array("cl_penetration_rel", "float64", ("t",), "penetration over the tool radius"),
        array("cl_curvature_per_mm", "float64", ("t",), "surface curvature across the rulings (1/mm)"),
        array("cl_local_gouge", "bool", ("t",), "concave curvature radius below the tool radius"),
        array("cl_global_gouge", "int64", ("t",), "sample points of other parts of the model inside the cutter"),
        array("patch_deviation_mm", "float64", ("np",), "largest distance of the surface from the mesh (mm)"),
        array("patch_twist_deg", "float64", ("np",), "largest twist of the surface"),
        array("surface_degree", "int64", ("ns",), "rail degree of each surface"),
        array("surface_knot_ptr", "int64", ("ns+1",), "surface -> its knots (CSR)"),
        array("surface_knots", "float64", ("kn",), "rail knot vectors"),
        array("surface_pole_ptr", "int64", ("ns+1",), "surface -> its poles (CSR)"),
        array("surface_poles_a_mm", "float64", ("po", 3), "poles of rail A (mm)"),
        array("surface_poles_b_mm", "float64", ("po", 3), "poles of rail B (mm)"),
    ),
    metrics={"patches": "milled patches", "twist_mean_deg": "mean surface twist",
             "deviation_max_mm": "largest deviation of a surface from the mesh (mm)"})


class Config(StageConfig):
    diagonal_mm: float | None = Field(200.0, gt=0, description="part size: the mesh is scaled so its bounding-box "
                                      "diagonal is this many mm (None: mesh units are millimetres)")
    tool_radius_mm: float = Field(3.0, gt=0, description="radius of the cylindrical flank cutter")
    extension_mm: float = Field(2.0, ge=0, description="how far the cutter runs past each rail")
    tool_side: Literal["normal", "opposite"] = Field("normal", description="cutter on the side the mesh "
                                                     "normals point to (outside of a closed mesh) or opposite")
    positions_per_strip: int = Field(2, ge=1, le=50, description="tool positions per strip (the first one on "
                                     "the mesh ruling)")
    sew_tolerance_mm: float = Field(0.01, gt=0, description="BRepBuilderAPI_Sewing tolerance")
    min_rulings: int = Field(2, ge=2, description="patches with fewer rulings are skipped")
    global_check: bool = Field(True, description="test every cutter cylinder against the faces of the other "
                               "patches and regions (point samples)")
    rail_degree: Literal["auto", "cubic", "linear"] = Field("auto", description="rails along the patch: cubic "
                                                            "B-splines; auto = linear for traced patches (their planar "
                                                            "quads), and for edge patches cubic unless that twists more "
                                                            "than linear rails by over 0.5° (fan strips)")
    export_iges: bool = True


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.fabrication import occ_export as OCC
    from pipeline.fabrication import ruled_surface as R
    from pipeline.fabrication import toolpath as TP
    from pipeline.geometry.core.quantities import face_normals
    from pipeline.geometry.core.topology import face_adjacency

    art = inputs["strips"]
    V, F = np.asarray(art.V), np.asarray(art.F)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) or 1.0
    scale = 1.0 if config.diagonal_mm is None else config.diagonal_mm / diag  # mm per mesh unit
    Vmm = V * scale
    N = face_normals(V, F)
    r, ext = config.tool_radius_mm, config.extension_mm
    side_sign = 1.0 if config.tool_side == "normal" else -1.0
    face_patch, face_strip = np.asarray(art.face_fields["patch"]), np.asarray(art.face_fields["strip"])
    patch_ptr = art.arrays["patch_ptr"]

    # patches -> one ruled surface each; rails shared by two patches (same vertex sequence) get one
    # parameter list and one degree, so both faces carry the identical curve there and sew without gaps
    patches = [p for p in R.strip_patch_rails(art.arrays) if len(p.A) >= config.min_rulings]
    degree = {"auto": None, "cubic": 3, "linear": 1}[config.rail_degree]
    params, degrees, shared_rails, conflicts = R.rail_parameters(patches, scale, degree)
    adj = face_adjacency(F)
    surfaces, orient, dev = [], [], []
    with context.progress(total=len(patches) + 1, desc="ruled surfaces", unit="patch") as bar:
        for pr, u, k in zip(patches, params, degrees):
            surf = R.fit_ruled_patch(pr.A * scale, pr.B * scale, u=u, degree=k)
            # tool side and deviation: against the mesh faces of the patch's strips
            strip_faces = R.patch_strip_faces(face_patch, face_strip, pr.patch, int(patch_ptr[pr.patch]) - pr.patch,
                                              len(pr.A) - 1, pr.traced)
            orient.append(R.surface_orientation(surf, N, strip_faces))
            dev.append(R.deviation_near_faces(surf, Vmm, F, adj, face_patch == pr.patch) if pr.traced
                       else R.deviation_from_strips(surf, [Vmm[F[fs]] for fs in strip_faces]))
            surfaces.append(surf)
            bar.update()

        # the sewn shell -> STEP / IGES, read back
        files, step = [], {}
        free_edges, valid = 0, False
        if surfaces:
            bar.set_description("milling: sew + STEP/IGES")
            shape, _, free_edges, valid = OCC.build_shell(surfaces, 1.0, config.sew_tolerance_mm)
            step_path = context.workdir / "surfaces.step"
            OCC.export_step(shape, step_path)
            files.append("surfaces.step")
            if config.export_iges:
                OCC.export_iges(shape, context.workdir / "surfaces.iges")
                files.append("surfaces.iges")
            step = OCC.read_step_report(step_path)

        # tool positions along every surface, gouge checks, CL files
        paths = [TP.patch_toolpath(surf, pr.A, pr.B, pr.rulings, config.positions_per_strip, r, ext, o * side_sign)
                 for surf, pr, o in zip(surfaces, patches, orient)]
        cat = TP.toolpath_table(paths, [pr.patch for pr in patches], ext)
        glob = np.zeros(len(cat["u"]), dtype=np.int64)
        if config.global_check and len(glob):
            glob = TP.gouges_outside_patch(cat["tip"], cat["axis"], cat["length"], cat["patch"], r, Vmm, F, face_patch)
        rows = [(int(p), int(ru), float(u), tip, ax, bool(lg), bool(gg > 0)) for p, ru, u, tip, ax, lg, gg in
                zip(cat["patch"], cat["ruling"], cat["u"], cat["tip"], cat["axis"], cat["local"], glob)]
        files += TP.write_cl_files(context.workdir, "toolpath", rows, r)
        bar.update()

    per_patch = [{"patch": pr.patch, "rulings": len(pr.A), "deviation_mm": float(d.max()) if len(d) else 0.0,
                  "twist_deg": float(np.degrees(R.ruling_twist(surf, R.sample_parameters(surf.u, 8)).max())),
                  "ruling_offset_mm": R.ruling_offset_from_mesh(surf),
                  "direction_error_rad": path.direction_error, "on_ruling_positions": path.on_ruling}
                 for pr, surf, d, path in zip(patches, surfaces, dev, paths)]
    dev = np.array([q["deviation_mm"] for q in per_patch])
    tw = np.array([q["twist_deg"] for q in per_patch])
    nrul = sum(q["rulings"] for q in per_patch)
    strips_total = sum(q["rulings"] - 1 for q in per_patch)
    metrics = {
        "patches": len(per_patch), "patches_in": len(patch_ptr) - 1, "rulings": nrul,
        "surfaces": len(surfaces), "tool_positions": len(cat["u"]),
        "deviation_max_mm": float(dev.max()) if len(dev) else 0.0,
        "deviation_mean_mm": float(dev.mean()) if len(dev) else 0.0,
        "twist_max_deg": float(tw.max()) if len(tw) else 0.0,
        "twist_mean_deg": float(tw.mean()) if len(tw) else 0.0,
        "patches_twist_over_1deg": int((tw > 1.0).sum()),
        "patches_folded": int((tw > 90.0).sum()),
        "shared_rails": shared_rails, "shared_rail_conflicts": conflicts,
        "twist_max_unfolded_deg": float(tw[tw <= 90.0].max()) if (tw <= 90.0).any() else 0.0,
        "patches_linear_rails": int(sum(1 for s in surfaces if s.degree == 1 and len(s.u) > 2)),
        "ruling_offset_max_mm": max((q["ruling_offset_mm"] for q in per_patch), default=0.0),
        "axis_direction_error_max_rad": max((q["direction_error_rad"] for q in per_patch), default=0.0),
        "overcut_max_mm": float(cat["overcut"].max()) if len(cat["u"]) else 0.0,
        "penetration_max_rel": float(cat["pen_rel"].max()) if len(cat["u"]) else 0.0,
        "local_gouge_positions": int(cat["local"].sum()), "global_gouge_positions": int((glob > 0).sum()),
        "step_valid": float(bool(step.get("valid", False)) and valid),
        "shell_valid": float(valid), "free_edges": free_edges,
        "step_faces": step.get("faces", 0), "step_bspline_faces": step.get("bspline_faces", 0),
        "step_v_degree_1_faces": step.get("v_degree_1_faces", 0), "step_shells": step.get("shells", 0),
        "step_iso_straightness_mm": step.get("iso_straightness", 0.0),
        "mm_per_unit": scale, "tool_radius_mm": r,
        "strips": strips_total,
    }
    arrays = {
        "cl_tip_mm": cat["tip"], "cl_axis": cat["axis"], "cl_patch": cat["patch"].astype(np.int64),
        "cl_ruling": cat["ruling"].astype(np.int64), "cl_u": cat["u"], "cl_twist_deg": cat["twist"],
        "cl_overcut_mm": cat["overcut"], "cl_penetration_rel": cat["pen_rel"], "cl_curvature_per_mm": cat["curv"],
        "cl_local_gouge": cat["local"].astype(bool), "cl_global_gouge": glob,
        "patch_deviation_mm": dev, "patch_twist_deg": tw,
        "surface_degree": np.array([s.degree for s in surfaces], dtype=np.int64),
        "surface_knot_ptr": np.concatenate([[0], np.cumsum([len(s.t) for s in surfaces])]).astype(np.int64),
        "surface_knots": np.concatenate([s.t for s in surfaces]) if surfaces else np.zeros(0),
        "surface_pole_ptr": np.concatenate([[0], np.cumsum([len(s.poles_a) for s in surfaces])]).astype(np.int64),
        "surface_poles_a_mm": np.vstack([s.poles_a for s in surfaces]) if surfaces else np.zeros((0, 3)),
        "surface_poles_b_mm": np.vstack([s.poles_b for s in surfaces]) if surfaces else np.zeros((0, 3)),
    }
    info = {"files": files, "step_report": step, "cl_format": "toolpath.csv: patch,ruling,u,x,y,z,i,j,k,"
            "local_gouge,global_gouge (tip in mm, unit axis tip->spindle); toolpath.apt: APT-CL GOTO/x,y,z,i,j,k "
            "with MULTAX/ON; UNVERIFIED for any specific machine",
            "per_patch": [{k: (round(v, 9) if isinstance(v, float) else v) for k, v in q.items()} for q in per_patch]}
    return MeshArtifact(V=V, F=F, face_fields={"patch": face_patch}, arrays=arrays, metrics=metrics, info=info)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The mesh (patches coloured) with the cutter axes drawn at every tool position (red: gouge)."""
    import matplotlib
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from pipeline.reports.preview import preview_figure, frame_3d_axes, save_png, shaded_face_colors

    V, F, m = artifact.V, artifact.F, artifact.metrics
    s = m.get("mm_per_unit", 1.0) or 1.0
    patch = np.asarray(artifact.face_fields["patch"])
    rgba = shaded_face_colors(V, F)
    inside = patch >= 0
    if inside.any():
        base = matplotlib.colormaps["tab20"]((patch[inside] % 20) / 19.0)
        rgba[inside, :3] = base[:, :3] * (rgba[inside, :3] / np.array([0.78, 0.80, 0.86]))
    plt, fig = preview_figure()
    ax = fig.add_subplot(111, projection="3d")
    ax.set_proj_type("ortho")
    ax.add_collection3d(Poly3DCollection(V[F], facecolors=rgba, edgecolors=(0, 0, 0, 0.04), linewidths=0.1))
    tip = np.asarray(artifact.arrays["cl_tip_mm"]) / s
    axis = np.asarray(artifact.arrays["cl_axis"])
    if len(tip):
        L = np.linalg.norm(V.max(axis=0) - V.min(axis=0)) * 0.08
        seg = np.stack([tip, tip + L * axis], axis=1)
        bad = np.asarray(artifact.arrays["cl_local_gouge"]) | (np.asarray(artifact.arrays["cl_global_gouge"]) > 0)
        colors = np.where(bad[:, None], [[0.85, 0.1, 0.1, 0.9]], [[0.05, 0.05, 0.05, 0.8]])
        ax.add_collection3d(Line3DCollection(seg, colors=colors, linewidths=0.5))
    frame_3d_axes(ax, V)
    ax.set_title(f"milling: {int(m.get('surfaces', 0))} ruled surfaces, dev {m.get('deviation_max_mm', 0):.3g} mm, "
                 f"twist {m.get('twist_max_unfolded_deg', 0):.2g}° "
                 f"(+{int(m.get('patches_folded', 0))} folded), STEP valid {bool(m.get('step_valid', 0))}", fontsize=10)
    fig.tight_layout()
    save_png(fig, path)
    plt.close(fig)
