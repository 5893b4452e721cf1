"""milling: one ruled B-spline surface per strip patch, sewn into shells, STEP/IGES, a flank-milling CL program.

Per patch of the strips stage (an ordered list of rulings, read as their end points), both rails are
interpolated by B-splines at ONE shared parameter list (mid-curve chord length), so the surface's
straight v-iso-lines at those parameters are the rulings (:mod:`pipeline.fabrication.ruled_surface`).
Rails are cubic for edge patches unless that twists more than linear rails; traced patches keep
linear rails (their planar-quad strips: the discrete developable itself).  The strips stage makes every
strip quad planar (``strips.planarize``), so a surface with linear rails is exactly developable: its
normal is constant along every ruling (no twist).  Patches that share a rail
or a boundary ruling (the same ruling end points) carry the identical boundary curve
(:mod:`pipeline.fabrication.rail_sharing`), so OCC sewing joins each connected group into one shell;
the faces are checked with ``BRepCheck_Analyzer``, written to ``surfaces.step`` (AP214, mm) and
``surfaces.iges``, and the STEP file is read back: shells, faces per shell, free edges, its area over
the mesh area (``step_area_share``, a sum) and the share of the mesh its faces cover, overlaps
counted once (``step_union_share``, :mod:`pipeline.geometry.core.coverage`), and twist and deviation
sampled on the surfaces it holds (:mod:`pipeline.fabrication.occ_export`).

A swarf (flank) cutter of radius r runs along each patch: per position the axis is the ruling, the
tip sits on rail A pushed back by the extension and offset by r along the tool-side normal
(:mod:`pipeline.fabrication.toolpath`).  Every position is checked against the whole developed mesh
(:mod:`pipeline.fabrication.collision`: the flat-ended cutter cylinder against every triangle near
it, exact); a position the model enters by more than ``collision_tolerance_mm`` is moved off the
surface along its normal until clear, by at most ``max_lift_mm`` (it then leaves that much material,
never entering the model), and dropped (not cut) if that does not clear it.  The CL
program (:mod:`pipeline.fabrication.cl_program`) cuts the collision-free runs of each patch, in a
greedy nearest-next order, reached from a clearance sphere around the part along the surface normal
(or, where the model is in the way, a tilted normal or the tool axis; run ends with no clear way are
not cut) and linked along it (the whole cutter outside it); it goes to
``toolpath.csv`` and ``toolpath.apt`` (formats in that module; unverified for any machine).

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
MOVE_CHECK_STEP_MM = 0.1   # a move between two cut positions is checked where the cutter has travelled this far
DESCRIPTION = "ruled B-spline surfaces per strip patch (STEP/IGES, sewn) and a flank-milling CL program"
INPUTS = ("strips",)

ARTIFACT = ArtifactSchema(
    face_fields=(face("patch", "int64", (), "the strips stage's patch of each face, -1 outside"),),
    arrays=(
        array("cl_tip_mm", "float64", ("t", 3), "tool tip of each tool position on the surface (mm; cut at "
              "cl_tip_mm + cl_lift_mm · cl_normal)"),
        array("cl_axis", "float64", ("t", 3), "unit tool axis, tip to spindle"),
        array("cl_patch", "int64", ("t",), "patch of the tool position"),
        array("cl_ruling", "int64", ("t",), "ruling index within the patch"),
        array("cl_u", "float64", ("t",), "surface parameter along the rails"),
        array("cl_twist_deg", "float64", ("t",), "twist of the surface along the ruling there"),
        array("cl_overcut_mm", "float64", ("t",), "largest overcut of the cutter there (mm)"),
        array("cl_penetration_rel", "float64", ("t",), "penetration over the tool radius"),
        array("cl_curvature_per_mm", "float64", ("t",), "surface curvature across the rulings (1/mm)"),
        array("cl_local_gouge", "bool", ("t",), "concave curvature radius below the tool radius"),
        array("cl_length_mm", "float64", ("t",), "length of the cutter segment checked: ruling + 2 extensions (mm)"),
        array("cl_model_penetration_mm", "float64", ("t",), "how deep the model enters the cutter (mm)"),
        array("cl_own_penetration_mm", "float64", ("t",), "the same, the faces of the position's own patch"),
        array("cl_near_penetration_mm", "float64", ("t",), "the same, faces around the patch (joined to it near "
              "the cutter)"),
        array("cl_remote_penetration_mm", "float64", ("t",), "the same, remote parts of the model"),
        array("cl_collides", "bool", ("t",), "penetration above the tolerance where the surface puts the cutter"),
        array("cl_normal", "float64", ("t", 3), "unit tool-side surface normal (the lift direction)"),
        array("cl_lift_mm", "float64", ("t",), "how far a colliding position is moved off along the normal to "
              "clear the model (0: not moved)"),
        array("cl_cut_penetration_mm", "float64", ("t",), "how deep the model enters the cutter where it cuts "
              "(lifted; unlifted where dropped)"),
        array("cl_dropped", "bool", ("t",), "collides even lifted by max_lift_mm: not cut"),
        array("cl_unreachable", "bool", ("t",), "would end a run with no collision-free way out to the clearance "
              "sphere: not cut"),
        array("patch_deviation_mm", "float64", ("np",), "largest distance of the surface from the mesh (mm)"),
        array("patch_twist_deg", "float64", ("np",), "largest twist of the surface"),
        array("patch_millable_share", "float64", ("np",), "share of the surface's area milled collision-free"),
        array("surface_patch", "int64", ("ns",), "the strips stage's patch of each surface"),
        array("surface_group", "int64", ("ns",), "group of patches joined by shared rails/rulings (one shell)"),
        array("surface_degree", "int64", ("ns",), "rail degree of each surface"),
        array("surface_knot_ptr", "int64", ("ns+1",), "surface -> its knots (CSR)"),
        array("surface_knots", "float64", ("kn",), "rail knot vectors"),
        array("surface_pole_ptr", "int64", ("ns+1",), "surface -> its poles (CSR)"),
        array("surface_poles_a_mm", "float64", ("po", 3), "poles of rail A (mm)"),
        array("surface_poles_b_mm", "float64", ("po", 3), "poles of rail B (mm)"),
    ),
    metrics={"patches": "milled patches", "twist_mean_deg": "mean surface twist",
             "deviation_max_mm": "largest deviation of a surface from the mesh (mm)",
             "millable_share": "share of the surfaces' area milled collision-free",
             "step_area_share": "area of the STEP faces over the mesh area (overlapping faces count twice)",
             "step_union_share": "share of the mesh area the STEP faces cover, overlaps counted once"})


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
    global_check: bool = Field(True, description="check every tool position against the whole model (the "
                               "cutter cylinder against every mesh triangle near it); off: every position is cut")
    collision_tolerance_mm: float = Field(0.01, ge=0, description="a position the model enters deeper than this "
                                          "is a collision and is not cut")
    clearance_mm: float = Field(10.0, gt=0, description="clearance of the linking moves: the sphere around the "
                                "part they run on is this much wider than the part (the whole cutter outside it)")
    max_lift_mm: float = Field(0.3, ge=0, description="a colliding position is moved off the surface along its "
                               "normal until clear, by at most this much (it then leaves that much material); "
                               "0: colliding positions are dropped")
    approach_mm: float = Field(5.0, gt=0, description="approach and retract distance along the way in and "
                               "out (the tool-side normal where it is clear)")
    feed_mm_per_min: float = Field(1000.0, gt=0, description="feed written for approach, cut and retract moves")
    rail_degree: Literal["auto", "cubic", "linear"] = Field("auto", description="rails along the patch: cubic "
                                                            "B-splines; auto = linear for traced patches (their planar "
                                                            "quads), and for edge patches cubic unless that twists more "
                                                            "than linear rails by over 0.5° (fan strips) or more "
                                                            "than cubic_twist_limit_deg")
    cubic_twist_limit_deg: float = Field(2.0, gt=0, le=180, description="auto rails: an edge patch keeps cubic "
                                         "rails only where they twist less than this (a flank-millable "
                                         "twist; the planarized linear rails do not twist) or no more than "
                                         "its linear rails")
    export_iges: bool = True


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.fabrication import cl_program as CL
    from pipeline.fabrication import collision as C
    from pipeline.fabrication import milling_metrics as MM
    from pipeline.fabrication import occ_export as OCC
    from pipeline.fabrication import rail_sharing as RS
    from pipeline.fabrication import ruled_surface as R
    from pipeline.fabrication import toolpath as TP
    from pipeline.geometry.core.coverage import COVER_TOLERANCE
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.core.quantities import face_areas, face_normals, mm_per_unit
    from pipeline.geometry.core.topology import face_adjacency

    art = inputs["strips"]
    V, F = np.asarray(art.V), np.asarray(art.F)
    scale = mm_per_unit(V, config.diagonal_mm)
    spaced_at = art.info.get("spacing_diagonal_mm", config.diagonal_mm)
    if spaced_at != config.diagonal_mm:
        context.note(f"the strips' trace_spacing_mm was given for a part {spaced_at} mm across its diagonal, but "
                     f"milling.diagonal_mm is {config.diagonal_mm}, so the rulings are "
                     f"{art.info['trace_spacing'] * scale:.3g} mm apart on the milled part; set strips.diagonal_mm "
                     "and milling.diagonal_mm to the same size")
    Vmm = V * scale
    N = face_normals(V, F)
    r, ext = config.tool_radius_mm, config.extension_mm
    side_sign = 1.0 if config.tool_side == "normal" else -1.0
    face_patch, face_strip = np.asarray(art.face_fields["patch"]), np.asarray(art.face_fields["strip"])
    patch_ptr = art.arrays["patch_ptr"]

    # patches -> one ruled surface each; neighbours (shared rails / boundary rulings) carry one curve
    patches = [p for p in R.strip_patch_rails(art.arrays) if len(p.A) >= config.min_rulings]
    links = RS.patch_links(patches)
    group = RS.patch_groups(len(patches), links)
    own_u = [R.shared_parameters(p.A, p.B) for p in patches]
    degree = {"auto": None, "cubic": 3, "linear": 1}[config.rail_degree]
    params, degrees, conflicts = RS.shared_rail_parameters(own_u, R.auto_rail_degrees(patches, own_u, scale, degree,
                                                                                  np.radians(config.cubic_twist_limit_deg)),
                                                           links)
    adj = face_adjacency(F)
    with context.progress(total=len(patches) + 2, desc="ruled surfaces", unit="patch") as bar:
        surfaces = []
        for pr, u, k in zip(patches, params, degrees):
            surfaces.append(R.fit_ruled_patch(pr.A * scale, pr.B * scale, u=u, degree=k))
            bar.update()
        surfaces, identical_rails = RS.share_rail_poles(surfaces, links)
        orient, dev = [], []
        for pr, surf in zip(patches, surfaces):  # tool side: the strips' faces; deviation: the faces around
            strip_faces = R.patch_strip_faces(face_patch, face_strip, pr.patch, int(patch_ptr[pr.patch]) - pr.patch,
                                              len(pr.A) - 1, pr.traced)
            orient.append(R.surface_orientation(surf, N, strip_faces))
            dev.append(R.deviation_near_faces(surf, Vmm, F, adj, face_patch == pr.patch))

        # the sewn shells -> STEP / IGES, read back and measured
        bar.set_description("milling: sew + STEP/IGES")
        files, step, step_q = [], {}, R.surface_twist_and_deviation([], None)
        free_edges, valid = 0, False
        if not surfaces:
            context.note(f"the strips stage found no patch of at least {config.min_rulings} rulings, "
                         "so no STEP/IGES surface is written; a longer develop schedule (more hinges) or a "
                         "larger strips.max_strip_twist_deg gives patches")
        if surfaces:
            shape, _, free_edges, valid = OCC.build_shell(surfaces, 1.0, config.sew_tolerance_mm)
            step_path = context.workdir / "surfaces.step"
            OCC.export_step(shape, step_path)
            files.append("surfaces.step")
            if config.export_iges:
                OCC.export_iges(shape, context.workdir / "surfaces.iges")
                files.append("surfaces.iges")
            back = OCC.read_step(step_path)
            step = OCC.step_report(back)
            read = OCC.ruled_bspline_faces(back)
            step_q = R.surface_twist_and_deviation(read, MeshDistance(Vmm, F))
            step_q["union_share"] = R.surface_union_share(read, Vmm, F, COVER_TOLERANCE * float(np.linalg.norm(np.ptp(Vmm, axis=0))))
            off_tol = 10 * config.sew_tolerance_mm + max((float(d.max()) for d in dev if len(d)), default=0.0)
            step["free_edges_off_boundary"] = R.curves_off_boundary(OCC.free_edge_samples(back), Vmm, F, off_tol)
        bar.update()

        # tool positions, every one against the whole model, the CL program
        bar.set_description("milling: toolpath + collisions")
        paths = [TP.patch_toolpath(surf, pr.A, pr.B, pr.rulings, config.positions_per_strip, r, ext, o * side_sign)
                 for surf, pr, o in zip(surfaces, patches, orient)]
        cat = TP.toolpath_table(paths, [pr.patch for pr in patches], ext)
        spheres = C.TriangleSpheres(Vmm, F)
        pen = (C.cutter_penetration(cat["tip"], cat["axis"], cat["length"], r, spheres, cat["patch"], face_patch, adj)
               if config.global_check else C.clear_penetration(len(cat["u"])))
        tol = config.collision_tolerance_mm
        collides = pen.depth > tol
        lift = C.lifted_positions(cat["tip"], cat["axis"], cat["length"], cat["normal"], r, spheres, pen.depth, tol,
                                  config.max_lift_mm)
        joined = cat["patch"][1:] == cat["patch"][:-1]
        lift, span_ok = (C.lifted_spans(cat["tip"], cat["axis"], cat["length"], cat["normal"], r, spheres, lift,
                                        joined, pen.depth, tol, config.max_lift_mm, step=MOVE_CHECK_STEP_MM)
                         if config.global_check else (lift, joined))
        cut_tip = cat["tip"] + lift.lift[:, None] * cat["normal"]
        if config.global_check:     # every run reached and left along a collision-free line
            runs, escape, unreachable = CL.reachable_runs(
                cat["patch"], ~lift.clear, span_ok, cut_tip, cat["axis"], cat["length"], cat["normal"], Vmm,
                config.clearance_mm, lambda t, a, ln: C.cutter_penetration(t, a, ln, r, spheres).depth, tol, 0.5 * r)
        else:
            runs, escape = CL.cutting_runs(cat["patch"], ~lift.clear, span_ok), cat["normal"]
            unreachable = np.zeros(len(cat["u"]), bool)
        dropped = ~lift.clear
        prog = CL.cl_program(runs, {**cat, "tip": cut_tip}, escape, Vmm, config.clearance_mm, config.approach_mm)
        move_pen = (CL.program_penetration(prog, lift.depth, r, spheres) if config.global_check
                    else np.zeros(len(prog.kind)))
        CL.write_cl_csv(context.workdir / "toolpath.csv", prog, move_pen, r, config.feed_mm_per_min, config.approach_mm)
        CL.write_cl_apt(context.workdir / "toolpath.apt", prog, r, config.feed_mm_per_min)
        files += ["toolpath.csv", "toolpath.apt"]
        bar.update()

    bounds = np.cumsum([0] + [len(p.positions.u) for p in paths])
    areas = np.array([CL.millable_areas(s, p.positions.u, (dropped | unreachable)[a:b], span_ok[a:max(b - 1, a)])
                      for s, p, a, b in zip(surfaces, paths, bounds[:-1], bounds[1:])]).reshape(-1, 2)
    unlifted = sum(CL.millable_areas(s, p.positions.u, collides[a:b])[1]
                   for s, p, a, b in zip(surfaces, paths, bounds[:-1], bounds[1:]))
    share = np.divide(areas[:, 1], areas[:, 0], out=np.zeros(len(areas)), where=areas[:, 0] > 0)
    per_patch = MM.patch_table(patches, surfaces, dev, paths, group, share, areas)
    dev = np.array([q["deviation_mm"] for q in per_patch])
    tw = np.array([q["twist_deg"] for q in per_patch])
    mesh_area = float(face_areas(Vmm, F).sum())
    metrics = {
        **MM.surface_metrics(per_patch, dev, tw, surfaces, len(patch_ptr) - 1),
        **MM.sharing_metrics(links, conflicts, identical_rails, group),
        **MM.toolpath_metrics(cat, per_patch),
        **MM.collision_metrics(pen, collides, prog, move_pen, tol, areas, share, mesh_area),
        "run_ends_off_normal": int((np.abs(np.einsum("ij,ij->i", escape, cat["normal"]) - 1) > 1e-12).sum()),
        "unreachable_positions": int(unreachable.sum()),
        **MM.lift_metrics(lift, collides, unlifted, float(areas[:, 0].sum())),
        "cut_spans_refused": int((joined & ~dropped[:-1] & ~dropped[1:] & ~span_ok).sum()),
        **MM.step_metrics(step, step_q, valid, free_edges, mesh_area),
        "mm_per_unit": scale, "tool_radius_mm": r,
    }
    arrays = {
        "cl_tip_mm": cat["tip"], "cl_axis": cat["axis"], "cl_patch": cat["patch"].astype(np.int64),
        "cl_ruling": cat["ruling"].astype(np.int64), "cl_u": cat["u"], "cl_twist_deg": cat["twist"],
        "cl_overcut_mm": cat["overcut"], "cl_penetration_rel": cat["pen_rel"], "cl_curvature_per_mm": cat["curv"],
        "cl_local_gouge": cat["local"].astype(bool), "cl_length_mm": cat["length"],
        "cl_model_penetration_mm": pen.depth, "cl_own_penetration_mm": pen.depth_own, "cl_near_penetration_mm": pen.depth_near,
        "cl_remote_penetration_mm": pen.depth_remote, "cl_collides": collides, "cl_normal": cat["normal"],
        "cl_lift_mm": lift.lift, "cl_cut_penetration_mm": lift.depth, "cl_dropped": dropped, "cl_unreachable": unreachable,
        "patch_deviation_mm": dev, "patch_twist_deg": tw, "patch_millable_share": share,
        "surface_patch": np.array([pr.patch for pr in patches], dtype=np.int64),
        "surface_group": group.astype(np.int64),
        **R.surface_arrays(surfaces),
    }
    info = {"files": files, "step_report": step, "cl_format": "toolpath.csv / toolpath.apt: see "
            "pipeline.fabrication.cl_program (moves link/down/approach/cut/retract/up; tip in mm, unit axis "
            "tip->spindle); UNVERIFIED for any specific machine",
            "per_patch": [{k: (round(v, 9) if isinstance(v, float) else v) for k, v in q.items()} for q in per_patch]}
    return MeshArtifact(V=V, F=F, face_fields={"patch": face_patch}, arrays=arrays, metrics=metrics, info=info)


def preview(artifact: MeshArtifact, path: Path) -> None:
    """The milling surfaces coloured by twist over the grey mesh, the spans that cannot be cut without
    the cutter entering the model in red (:func:`pipeline.reports.surfaces.render_milling_surfaces`)."""
    from pipeline.reports.surfaces import render_milling_surfaces

    render_milling_surfaces(artifact, path)


def figures(artifact: MeshArtifact, folder: Path) -> list[tuple[str, str]]:
    """The run report's pictures of this stage, drawn into ``folder``: the surfaces by twist with the
    unmillable spans from the back, and the collision-free share per patch. Returns ``[(title, file)]``."""
    from pipeline.reports.surfaces import plot_millable_share, render_milling_surfaces

    render_milling_surfaces(artifact, folder / "surfaces_back.png", azim=-35.0)
    plot_millable_share(artifact, folder / "millable_share.png")
    return [("Milling surfaces by twist, unmillable spans in red (from behind)", "surfaces_back.png"),
            ("Milling: collision-free share of each patch", "millable_share.png")]
