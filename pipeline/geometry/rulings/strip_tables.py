"""The strips stage's tables: every ruling, patch, strip and planar polygon as flat (CSR) arrays.

Rulings are numbered edge chains first (:class:`~pipeline.geometry.rulings.edge_strips.StripData`),
then the traced rulings of every traced patch (:class:`~pipeline.geometry.rulings.traced_strips.TracedStrips`);
patches likewise, edge patches first.  The arrays are those the strips stage declares (module
docstring of ``stages/strips.py``): :func:`ruling_table`, :func:`patch_table`, :func:`polygon_table`;
:func:`strip_tables` adds the per-vertex and per-face fields and the quality metrics (planarity of
each strip's quad, ``max |n·(x − c)|`` of the fitted plane; straightness of each ruling, the largest
distance of its points to the end-point line; area shares).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.core.coverage import COVER_TOLERANCE, covered_share, quad_triangles, quads_covered_by_others
from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import face_areas
from pipeline.geometry.rulings.edge_strips import VERTEX_CLASS_NAMES, plane_fit_error, region_outlines
from pipeline.geometry.rulings.planarize import (planarize_strip_arrays, quad_planarity, quad_planarity_metrics,
                                                 strip_quad_points)
from pipeline.geometry.rulings.traced_strips import quad_mesh_distance

EDGE_KINDS = ["flat", "ruling", "seam", "other bent"]
PER_STRIP = ("strip_planarity", "strip_region_planarity", "strip_deviation")   # arrays with one row per strip


@dataclass(frozen=True)
class StripTables:
    """What :func:`strip_tables` returns: the fields and arrays of the strips artifact, its metrics and
    a small JSON ``info``."""

    vertex_fields: dict
    face_fields: dict
    arrays: dict
    metrics: dict
    info: dict

# The final strip check samples each quad on a 13 x 13 grid: it holds the 7 x 7 points at which the
# milling stage measures a linear span (ruled_surface.deviation_from_surface: parameters k/6), so
# no kept strip can measure farther there (a 9 x 9 grid let spot's strips through at 0.295 mm that
# the milling stage measured at 0.317 mm).
DEVIATION_GRID = 13
# with planarize, a strip whose quad it could not make planar (a point would have moved past its cap)
# is taken out when its planarity (diagonal distance over mean diagonal) stays above this, the milling
# target's bound for every quad (planarized quads are at ~1e-7)
PLANARITY_KEEP = 1e-2


def _traced_list(traced) -> list:
    return traced.patches if traced is not None else []


def ruling_polylines(V, d, traced) -> list:
    """Every ruling as a polyline ``(p,3)``: the edge chains, then the rulings of every traced patch."""
    return [V[c] for c in d.rulings] + [q for p in _traced_list(traced) for q in p.polylines]


def ruling_table(V, d, traced) -> dict:
    """The ``ruling_*`` arrays: end points and end vertices (-1 for traced rulings), the polylines and
    the edge chains as CSR, straightness, end-to-end length and unit direction, the flat regions on
    either side, mean |dihedral| and the crease flag (both only for edge rulings)."""
    ke = len(d.rulings)
    tp = _traced_list(traced)
    polylines = ruling_polylines(V, d, traced)
    k = len(polylines)
    end_vertices = np.full((k, 2), -1, dtype=np.int64)
    end_vertices[:ke] = [(c[0], c[-1]) for c in d.rulings] if ke else np.zeros((0, 2), np.int64)
    ends = np.array([[q[0], q[-1]] for q in polylines]).reshape(k, 2, 3)
    length = np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)
    direction = (ends[:, 1] - ends[:, 0]) / np.maximum(length, 1e-300)[:, None]
    straight = np.concatenate([d.ruling_straightness, np.concatenate([p.straightness for p in tp]) if tp
                               else np.zeros(0)])
    point_ptr = np.concatenate([[0], np.cumsum([len(q) for q in polylines])]).astype(np.int64)
    ruling_ptr = np.zeros(k + 1, dtype=np.int64)
    ruling_ptr[1:ke + 1] = np.cumsum([len(c) for c in d.rulings])
    ruling_ptr[ke + 1:] = ruling_ptr[ke]
    regions = np.full((k, 2), -1, dtype=np.int64)
    regions[:ke] = d.ruling_regions
    dihedral = np.zeros(k)
    dihedral[:ke] = d.ruling_dihedral
    crease = np.zeros(k, dtype=bool)
    crease[:ke] = d.ruling_crease
    return {
        "ruling_vertices": _cat(list(d.rulings), np.int64), "ruling_ptr": ruling_ptr,
        "ruling_points": np.concatenate(polylines) if k else np.zeros((0, 3)), "ruling_point_ptr": point_ptr,
        "ruling_ends": ends, "ruling_end_vertices": end_vertices, "ruling_traced": np.arange(k) >= ke,
        "ruling_straightness": straight.astype(float), "ruling_length": length.astype(float),
        "ruling_regions": regions, "ruling_direction": direction, "ruling_dihedral": dihedral,
        "ruling_crease": crease,
    }


def _cat(xs: list, dtype) -> np.ndarray:
    return np.concatenate(xs).astype(dtype) if xs else np.zeros(0, dtype)


def patch_table(V, F, d, edge_patches: list, traced, ends: np.ndarray):
    """``(arrays, face_patch, face_strip)``: the ``patch_*`` arrays (CSR of ordered ruling ids and
    their reading direction, strip regions, closed and traced flags) and ``strip_planarity`` /
    ``strip_region_planarity`` per strip in patch order; per face the patch and the global strip index
    (patch ``p``'s strips are ``patch_ptr[p] - p + j``), -1 outside.  ``ends (k,2,3)``: the rulings' end
    points (:func:`ruling_table`)."""
    ke = len(d.rulings)
    tp = _traced_list(traced)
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
    patch_ptr = np.concatenate([[0], np.cumsum([len(x) for x in p_rulings])]).astype(np.int64)
    arrays = {
        "patch_rulings": _cat(p_rulings, np.int64), "patch_reversed": _cat(p_rev, bool), "patch_ptr": patch_ptr,
        "patch_strips": _cat(p_strips, np.int64), "patch_closed": np.asarray(p_closed, dtype=bool),
        "patch_traced": np.asarray(p_traced, dtype=bool),
        "strip_planarity": np.asarray(s_plan, float), "strip_region_planarity": np.asarray(s_reg_plan, float),
    }
    return arrays, face_patch, face_strip


def polygon_table(V, F, d, face_patch: np.ndarray, areas: np.ndarray) -> dict:
    """The planar polygons: every flat region that is not an edge strip and holds no patch face, with
    its outline loops (CSR: polygon -> loops -> vertices, region on the left), area and plane-fit
    error."""
    nreg = len(d.region_is_strip)
    outlines = region_outlines(F, d.face_region, nreg)
    by_region = np.argsort(d.face_region, kind="stable")
    cuts = np.searchsorted(d.face_region[by_region], np.arange(nreg + 1))
    faces_of = [by_region[cuts[r]:cuts[r + 1]] for r in range(nreg)]
    touched = np.zeros(nreg, dtype=bool)
    touched[d.face_region[face_patch >= 0]] = True
    polys = np.flatnonzero(~d.region_is_strip & ~touched)
    loops = [lp for r in polys for lp in outlines[r]]
    return {
        "polygon_region": polys.astype(np.int64),
        "polygon_loop_ptr": np.concatenate([[0], np.cumsum([len(outlines[r]) for r in polys])]).astype(np.int64),
        "loop_vertex_ptr": np.concatenate([[0], np.cumsum([len(lp) for lp in loops])]).astype(np.int64),
        "loop_vertices": np.concatenate(loops).astype(np.int64) if loops else np.zeros(0, np.int64),
        "polygon_area": np.bincount(d.face_region, weights=areas, minlength=nreg)[polys],
        "polygon_planarity": np.array([plane_fit_error(V[np.unique(F[faces_of[r]])]) for r in polys]),
    }


def ruling_field_angles(d, direction: np.ndarray, field: np.ndarray) -> np.ndarray:
    """Angle (degrees) between each edge ruling and the per-vertex ruling line field ``field (n,3)`` at
    the ruling's interior (hinge) vertices, ``arccos |f̂ · r̂|``; empty when no ruling has one."""
    inner = [(np.repeat(r, len(c) - 2), c[1:-1]) for r, c in enumerate(d.rulings) if len(c) > 2]
    if not inner:
        return np.zeros(0)
    rid = np.concatenate([a for a, _ in inner])
    vid = np.concatenate([b for _, b in inner])
    f = field[vid] / np.maximum(np.linalg.norm(field[vid], axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", f, direction[rid])), 0, 1)))


def quad_areas(Q: np.ndarray) -> np.ndarray:
    """``(s,)`` area of each quad ``Q (s,4,3)`` = ``(A_j, B_j, B_{j+1}, A_{j+1})`` as its two triangles
    ``(A_j, B_j, B_{j+1})`` and ``(A_j, B_{j+1}, A_{j+1})`` (exact for a planar quad)."""
    a = np.linalg.norm(np.cross(Q[:, 1] - Q[:, 0], Q[:, 2] - Q[:, 0]), axis=1)
    b = np.linalg.norm(np.cross(Q[:, 2] - Q[:, 0], Q[:, 3] - Q[:, 0]), axis=1)
    return 0.5 * (a + b)


def without_strips(arrays: dict, face_patch: np.ndarray, face_strip: np.ndarray, keep: np.ndarray):
    """``(patch updates, face_patch, face_strip)``: the patches with the strips where ``keep (s,)`` is False
    taken out (strips in patch order, as ``strip_planarity``).  A patch splits into its runs of kept
    strips; a closed patch that loses a strip opens there (its runs start after the first lost strip);
    runs without a strip go.  Patch, strip and face numbers follow the new order; the faces of a lost
    strip belong to no patch.  ``updates`` replaces the ``patch_*`` arrays and the per-strip arrays
    (:data:`PER_STRIP`, those present); the rulings themselves stay."""
    pr, rev = np.asarray(arrays["patch_rulings"]), np.asarray(arrays["patch_reversed"])
    ptr, regions = np.asarray(arrays["patch_ptr"]), np.asarray(arrays["patch_strips"])
    closed, traced = np.asarray(arrays["patch_closed"]), np.asarray(arrays["patch_traced"])
    keep = np.asarray(keep, bool)
    runs = []              # (old patch, ruling positions within it, old global strip ids, closed)
    # per patch (a few hundred at most): the runs of its few strips
    for p in range(len(ptr) - 1):
        n = int(ptr[p + 1] - ptr[p])
        strip0 = int(ptr[p]) - p
        ok = keep[strip0:strip0 + n - 1]
        if ok.all():
            if n >= 2:
                runs.append((p, np.arange(n), strip0 + np.arange(n - 1), bool(closed[p])))
            continue
        # strip j joins ruling positions j and j+1; a closed patch repeats its first ruling last, so
        # read cyclically from just after its first lost strip
        order = np.roll(np.arange(n - 1), -(int(np.flatnonzero(~ok)[0]) + 1)) if closed[p] else np.arange(n - 1)
        cut = np.flatnonzero(~ok[order])
        for a, b in zip(np.concatenate([[-1], cut]), np.concatenate([cut, [n - 1]])):
            strips = order[a + 1:b]
            if len(strips):
                runs.append((p, np.append(strips, strips[-1] + 1), strip0 + strips, False))
    old_strips = np.concatenate([r[2] for r in runs]).astype(np.int64) if runs else np.zeros(0, np.int64)
    new_strip = np.full(len(keep), -1, dtype=np.int64)
    new_strip[old_strips] = np.arange(len(old_strips))
    strip_patch = np.repeat(np.arange(len(runs)), [len(r[2]) for r in runs]).astype(np.int64)
    out_strip = np.where(face_strip >= 0, new_strip[np.maximum(face_strip, 0)], -1)
    out_patch = (np.where(out_strip >= 0, strip_patch[np.maximum(out_strip, 0)], -1) if len(strip_patch)
                 else np.full_like(out_strip, -1))
    rulings = [int(ptr[p]) + pos for p, pos, _, _ in runs]
    updates = {
        "patch_rulings": _cat([pr[r] for r in rulings], np.int64),
        "patch_reversed": _cat([rev[r] for r in rulings], bool),
        "patch_ptr": np.concatenate([[0], np.cumsum([len(r) for r in rulings])]).astype(np.int64),
        "patch_strips": regions[old_strips],
        "patch_closed": np.array([c for *_, c in runs], dtype=bool),
        "patch_traced": np.array([traced[p] for p, *_ in runs], dtype=bool),
        **{key: np.asarray(arrays[key])[old_strips] for key in PER_STRIP if key in arrays},
    }
    return updates, out_patch, out_strip


def overlapping_strips(X: np.ndarray, quads: np.ndarray, arrays: dict, keep: np.ndarray) -> np.ndarray:
    """``(s,) bool``: the kept strip quads ``X[quads]`` that lie over another patch's kept quads
    (:func:`~pipeline.geometry.core.coverage.quads_covered_by_others`, patches with more strips first,
    within twice the largest ``strip_deviation`` of the kept quads: two strips that far from the mesh
    can be that far apart over the same faces).  The tracer seeds its spines on faces no patch holds,
    but a straightened ruling can reach over a neighbour's strips; where it does, the second surface
    would be milled and written to STEP twice."""
    ptr = np.asarray(arrays["patch_ptr"], np.int64)
    group = np.repeat(np.arange(len(ptr) - 1), np.maximum(np.diff(ptr) - 1, 0))
    out = np.zeros(len(quads), dtype=bool)
    on = np.flatnonzero(keep)
    if len(on) < 2:
        return out
    tol = 2.0 * float(np.asarray(arrays["strip_deviation"])[on].max())
    out[on] = quads_covered_by_others(X, quads[on], group[on], max(tol, 1e-12))
    return out


def strip_tables(V, F, d, edge_patches: list, traced, trace_defect: float,
                 ruling_field: np.ndarray | None = None, planarize_move: float | None = None,
                 max_deviation: float | None = None) -> StripTables:
    """All of the strips artifact but the mesh: :func:`ruling_table`, :func:`patch_table` and
    :func:`polygon_table` with ``edge_kind``; face fields ``region``, ``patch``, ``strip``, ``is_strip``;
    vertex field ``class`` (and ``ruling_field`` as ``ruling`` when given); metrics (``d.stats`` first,
    then counts, area shares, the largest planarity and straightness errors; with ``traced``, the
    share of the area off the seams — every corner ``|K| <= trace_defect`` — and how much of it strips
    cover; with ``ruling_field``, the agreement of the edge rulings with it, :func:`ruling_field_angles`).
    With ``planarize_move`` (a fraction of the bounding diagonal) the strip quads are made planar first
    (:func:`~pipeline.geometry.rulings.planarize.planarize_strip_arrays`: ruling end points moved by at
    most that much; the ruling arrays and ``strip_planarity`` describe the moved rulings), and the metrics
    add the quad planarity before and the largest move (also over the diagonal); the quad planarity
    (:func:`~pipeline.geometry.rulings.planarize.quad_planarity`, max and mean) is always reported.
    Then each strip quad's distance from the mesh is measured
    (:func:`~pipeline.geometry.rulings.traced_strips.quad_mesh_distance`, ``strip_deviation``); with
    ``max_deviation`` (mesh units) the strips farther than that are taken out (:func:`without_strips`:
    planarize moves the ends after the tracer checked its strips, so only this check holds for the
    output), counted in ``strips_off_mesh``, and with ``planarize_move`` so are the strips planarize left
    non-planar (over ``PLANARITY_KEEP``; ``strips_non_planar``); ``strip_deviation_max`` is over the strips kept, and
    ``strip_quad_area_share`` is the kept quads' own area over the mesh's (:func:`quad_areas`, a sum:
    overlapping patches count twice), ``strip_union_share`` the share of the mesh they cover, overlaps
    counted once (:func:`~pipeline.geometry.core.coverage.covered_share`, within ``COVER_TOLERANCE`` of
    the diagonal); ``strip_area_share`` counts the faces each strip is given, up to half a spacing
    beyond its quad."""
    areas = face_areas(V, F)
    total = max(float(areas.sum()), 1e-300)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    arrays = ruling_table(V, d, traced)
    ke, k = len(d.rulings), len(arrays["ruling_length"])
    k_t = k - ke
    patches, face_patch, face_strip = patch_table(V, F, d, edge_patches, traced, arrays["ruling_ends"])
    arrays.update(patches)
    arrays["edge_kind"] = d.edge_kind
    if planarize_move is not None:
        moved, planar = planarize_strip_arrays(arrays, planarize_move * diag)
        arrays.update(moved)
        planar["planarize_move_over_diag"] = planar["planarize_move_max"] / max(diag, 1e-300)
    _, X, quads = strip_quad_points(arrays)
    if planarize_move is None:
        planar = quad_planarity_metrics(X, quads)
    arrays["strip_deviation"] = quad_mesh_distance(MeshDistance(V, F), X[quads], samples=DEVIATION_GRID)
    keep = (arrays["strip_deviation"] <= max_deviation if max_deviation is not None
            else np.ones(len(quads), dtype=bool))
    non_planar = (quad_planarity(X[quads]) > PLANARITY_KEEP if planarize_move is not None and len(quads)
                  else np.zeros(len(quads), dtype=bool))
    keep &= ~non_planar
    overlapping = overlapping_strips(X, quads, arrays, keep)
    keep &= ~overlapping
    if not keep.all():
        updates, face_patch, face_strip = without_strips(arrays, face_patch, face_strip, keep)
        arrays.update(updates)
    planar["strip_quad_area_share"] = float(quad_areas(X[quads])[keep].sum()) / total if len(quads) else 0.0
    planar["strip_union_share"] = covered_share(V, F, X, quad_triangles(quads[keep]), COVER_TOLERANCE * diag)
    planar["strips_off_mesh"] = int((~keep & ~non_planar & ~overlapping).sum())
    planar["strips_overlapping"] = int(overlapping.sum())
    planar["strips_non_planar"] = int(non_planar.sum())
    if not keep.all():      # the planarity of the strips kept
        planar.update(quad_planarity_metrics(X, quads[keep]))
    planar["strip_deviation_max"] = float(arrays["strip_deviation"].max()) if len(arrays["strip_deviation"]) else 0.0
    length, straight = arrays["ruling_length"], arrays["ruling_straightness"]
    s_plan, s_reg_plan = arrays["strip_planarity"], arrays["strip_region_planarity"]
    p_traced = arrays["patch_traced"]

    rel = straight / np.maximum(length, 1e-300) if k else np.zeros(0)
    strip_area = float(areas[face_strip >= 0].sum())
    metrics = {key: float(val) for key, val in d.stats.items()}
    metrics.update({
        "rulings": k, "edge_rulings": ke, "traced_rulings": k_t,
        "patches": len(p_traced), "edge_patches": int((~p_traced).sum()), "traced_patches": int(p_traced.sum()),
        "strips": len(s_plan), "traced_strips": int((np.diff(arrays["patch_ptr"]) - 1)[p_traced].sum()),
        "strip_area_share": strip_area / total, "patch_area_share": float(areas[face_patch >= 0].sum()) / total,
        "traced_area_share": float(areas[np.isin(face_patch, np.flatnonzero(p_traced))].sum()) / total,
        "planarity_error_max": float(s_plan.max()) if len(s_plan) else 0.0,
        "planarity_error_over_diag": float(s_plan.max()) / diag if len(s_plan) else 0.0,
        "region_planarity_error_max": float(s_reg_plan.max()) if len(s_reg_plan) else 0.0,
        "straightness_error_max": float(straight.max()) if k else 0.0,
        "straightness_error_rel_max": float(rel.max()) if k else 0.0,
        "ruling_length_mean": float(length.mean()) if k else 0.0,
        "area": total,
        **planar,
    })
    if traced is not None:
        off_seam = (np.abs(traced.defect) <= trace_defect)[F].all(axis=1)
        dev_area = max(float(areas[off_seam].sum()), 1e-300)
        metrics["developable_area_share"] = dev_area / total
        metrics["developable_area_covered"] = float(areas[off_seam & (face_strip >= 0)].sum()) / dev_area
        metrics["traced_allowed_area_share"] = float(areas[traced.allowed].sum()) / total
        metrics["traced_spines"] = traced.stats["spines"]
        if k_t:
            metrics["traced_straightness_rel_max"] = float(rel[ke:].max())
            metrics["traced_ruling_length_mean"] = float(length[ke:].mean())
    vfields = {"class": d.vertex_class.astype(np.int8)}
    if ruling_field is not None:
        field = np.asarray(ruling_field, float)
        vfields["ruling"] = field
        ang = ruling_field_angles(d, arrays["ruling_direction"], field)
        if len(ang):
            metrics["ruling_field_angle_mean_deg"] = float(ang.mean())
            metrics["ruling_field_angle_p90_deg"] = float(np.percentile(ang, 90))
    polygons = polygon_table(V, F, d, face_patch, areas)
    metrics["planar_polygons"] = len(polygons["polygon_region"])
    metrics["planar_polygon_area_share"] = float(polygons["polygon_area"].sum() / total)
    metrics["planar_polygon_planarity_max"] = (float(polygons["polygon_planarity"].max())
                                              if len(polygons["polygon_region"]) else 0.0)
    arrays.update(polygons)
    ffields = {"region": d.face_region.astype(np.int64), "patch": face_patch, "strip": face_strip,
               "is_strip": face_strip >= 0}
    info = {"dihedral_tol_deg": float(np.degrees(d.dihedral_tol)), "vertex_classes": list(VERTEX_CLASS_NAMES),
            "edge_kinds": EDGE_KINDS}
    if traced is not None:
        info["traced"] = {key: int(v) for key, v in traced.stats.items()}
    return StripTables(vertex_fields=vfields, face_fields=ffields, arrays=arrays, metrics=metrics, info=info)
