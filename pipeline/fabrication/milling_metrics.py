"""The milling stage's numbers: the per-patch table and the metrics of surfaces, sharing, toolpath,
collisions and the STEP file read back (plain dicts of floats, from the fabrication modules' outputs)."""

from __future__ import annotations

import numpy as np

from pipeline.fabrication.ruled_surface import ruling_offset_from_mesh, ruling_twist, sample_parameters


def patch_table(patches: list, surfaces: list, deviations: list, paths: list, group: np.ndarray,
                share: np.ndarray, areas: np.ndarray) -> list[dict]:
    """One row per milled patch: its strips patch, rulings, sewing group, deviation (mm, largest over
    its spans ``deviations[i]``), twist (°, sampled at 8 points per span), ruling offset, collision-free
    share and area (mm², ``areas[i] = (area, millable area)``), the tool axis' direction error and the
    number of positions on mesh rulings (``paths``: the :class:`~pipeline.fabrication.toolpath.PatchToolpath`)."""
    return [{"patch": pr.patch, "rulings": len(pr.A), "group": int(g),
             "deviation_mm": float(d.max()) if len(d) else 0.0,
             "twist_deg": float(np.degrees(ruling_twist(surf, sample_parameters(surf.u, 8)).max())),
             "ruling_offset_mm": ruling_offset_from_mesh(surf), "millable_share": float(sh), "area_mm2": float(ar[0]),
             "direction_error_rad": path.direction_error, "on_ruling_positions": path.on_ruling}
            for pr, surf, d, path, g, sh, ar in zip(patches, surfaces, deviations, paths, group, share, areas)]


def surface_metrics(per_patch: list, dev: np.ndarray, tw: np.ndarray, surfaces: list, patches_in: int) -> dict:
    """Deviation (mm), twist (°) and counts of the surfaces, from the per-patch table and its columns
    ``dev`` and ``tw``; ``patches_in`` the strips stage's patches."""
    return {
        "patches": len(per_patch), "patches_in": patches_in, "rulings": sum(q["rulings"] for q in per_patch),
        "surfaces": len(surfaces), "strips": sum(q["rulings"] - 1 for q in per_patch),
        "deviation_max_mm": float(dev.max()) if len(dev) else 0.0,
        "deviation_mean_mm": float(dev.mean()) if len(dev) else 0.0,
        "twist_max_deg": float(tw.max()) if len(tw) else 0.0,
        "twist_mean_deg": float(tw.mean()) if len(tw) else 0.0,
        "patches_twist_over_1deg": int((tw > 1.0).sum()), "patches_folded": int((tw > 90.0).sum()),
        "twist_max_unfolded_deg": float(tw[tw <= 90.0].max()) if (tw <= 90.0).any() else 0.0,
        "patches_linear_rails": int(sum(1 for s in surfaces if s.degree == 1 and len(s.u) > 2)),
        "ruling_offset_max_mm": max((q["ruling_offset_mm"] for q in per_patch), default=0.0),
    }


def sharing_metrics(links, conflicts: int, identical: int, group: np.ndarray) -> dict:
    """What the patches share (:class:`~pipeline.fabrication.rail_sharing.PatchLinks`): rails shared
    whole or in part, boundary rulings, parameter conflicts, rails made one curve, and the groups
    sewing should join (one shell each)."""
    return {"shared_rails": int(links.whole.sum()), "shared_rails_in_part": int((~links.whole).sum()),
            "shared_rulings": len(links.rulings), "shared_rail_conflicts": conflicts, "identical_rails": identical,
            "patch_groups": int(group.max()) + 1 if len(group) else 0}


def toolpath_metrics(cat: dict, per_patch: list) -> dict:
    """Positions, axis direction error, overcut, ruling penetration and local gouges of the tool
    positions ``cat`` (:func:`~pipeline.fabrication.toolpath.toolpath_table`)."""
    any_ = len(cat["u"]) > 0
    return {"tool_positions": len(cat["u"]),
            "axis_direction_error_max_rad": max((q["direction_error_rad"] for q in per_patch), default=0.0),
            "overcut_max_mm": float(cat["overcut"].max()) if any_ else 0.0,
            "penetration_max_rel": float(cat["pen_rel"].max()) if any_ else 0.0,
            "local_gouge_positions": int(cat["local"].sum())}


def collision_metrics(pen, collides: np.ndarray, prog, move_pen: np.ndarray, tol: float, areas: np.ndarray,
                      share: np.ndarray, mesh_area: float) -> dict:
    """Collisions of the tool positions (``pen``: :class:`~pipeline.fabrication.collision.Penetration`,
    ``collides`` over ``tol`` mm) split by where the model enters (own patch, its surroundings, remote),
    what the CL program ``prog`` cuts (positions, runs, their deepest penetration; linking moves that
    run into the model, ``move_pen`` per move) and the collision-free share of the surfaces' area
    (``areas (ns, 2)`` area and millable area per surface, ``share`` their ratio) and of the mesh."""
    total, milled = float(areas[:, 0].sum()), float(areas[:, 1].sum())
    return {
        "collision_positions": int(collides.sum()), "collision_positions_own": int((pen.depth_own > tol).sum()),
        "collision_positions_near": int((pen.depth_near > tol).sum()),
        "collision_positions_remote": int((pen.depth_remote > tol).sum()),
        "global_gouge_positions": int((np.maximum(pen.depth_near, pen.depth_remote) > tol).sum()),
        "model_penetration_max_mm": float(pen.depth.max(initial=0.0)),
        "cut_positions": int((prog.kind == 3).sum()), "cut_runs": len(prog.runs),
        "cut_penetration_max_mm": float(move_pen[prog.kind == 3].max(initial=0.0)),
        "link_moves_colliding": int(((prog.kind != 3) & (move_pen > tol)).sum()),
        "millable_share": milled / total if total > 0 else 0.0,
        "millable_area_over_mesh": milled / mesh_area if mesh_area > 0 else 0.0,
        "millable_share_patch_min": float(share.min()) if len(share) else 0.0,
        "clearance_radius_mm": prog.radius, "collision_tolerance_mm": tol,
    }


def lift_metrics(lift, collides: np.ndarray, unlifted_area: float, total_area: float) -> dict:
    """What moving colliding positions off the surface did (``lift``:
    :class:`~pipeline.fabrication.collision.Lift`, ``collides`` before it): positions lifted clear and
    dropped, the lifts (mm) and the collision-free share of the surfaces' area without lifting
    (``unlifted_area`` over ``total_area``)."""
    lifted = collides & lift.clear
    return {"lifted_positions": int(lifted.sum()), "dropped_positions": int((~lift.clear).sum()),
            "lift_max_mm": float(lift.lift.max(initial=0.0)),
            "lift_mean_mm": float(lift.lift[lifted].mean()) if lifted.any() else 0.0,
            "millable_share_unlifted": unlifted_area / total_area if total_area > 0 else 0.0}


def step_metrics(step: dict, quality: dict, valid: bool, free_edges: int, mesh_area: float) -> dict:
    """The STEP file read back (:func:`~pipeline.fabrication.occ_export.step_report`, plus
    ``free_edges_off_boundary``), the twist / deviation sampled on its faces (``quality``:
    :func:`~pipeline.fabrication.ruled_surface.surface_twist_and_deviation`), the sewing's own
    validity and free edges, and the STEP area over ``mesh_area`` (a sum: overlapping faces count twice;
    ``step_union_share``, from ``quality["union_share"]``, counts them once)."""
    per_shell = step.get("faces_per_shell", [])
    area = step.get("area", 0.0)
    return {
        "step_valid": float(bool(step.get("valid", False)) and valid), "shell_valid": float(valid),
        "free_edges": free_edges, "step_free_edges": step.get("free_edges", 0),
        "step_free_edges_off_boundary": step.get("free_edges_off_boundary", 0),
        "step_faces": step.get("faces", 0), "step_bspline_faces": step.get("bspline_faces", 0),
        "step_v_degree_1_faces": step.get("v_degree_1_faces", 0), "step_shells": step.get("shells", 0),
        "step_faces_per_shell_mean": float(np.mean(per_shell)) if per_shell else 0.0,
        "step_faces_per_shell_max": int(max(per_shell, default=0)),
        "step_iso_straightness_mm": step.get("iso_straightness", 0.0),
        "step_area_mm2": area, "step_area_share": area / mesh_area if mesh_area > 0 else 0.0,
        "step_twist_mean_deg": quality["twist_mean"], "step_twist_max_deg": quality["twist_max"],
        "step_deviation_mean_mm": quality["deviation_mean"], "step_deviation_max_mm": quality["deviation_max"],
        "step_union_share": quality.get("union_share", 0.0),
    }
