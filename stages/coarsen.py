"""coarsen: reduce the input to a clean, well-shaped coarse mesh for the developable flow.

The paper fed its flow 1–5k-face meshes of near-equilateral triangles (thesis §7.3). We decimate with
quadric error metrics and then remesh isotropically (split / collapse / flip to valence 6 / tangential
relaxation / projection onto the input), keeping boundary loops and topology
(:func:`pipeline.geometry.remeshing.coarsen.coarsen_mesh`); an input with fewer faces than the target
is remeshed up to it instead (``refine_below_target``), so a low-poly model gets the same resolution
and well-shaped triangles as a dense one. An optional pre-smoothing flow with the
Hessian or Laplacian energies (§6.3.4.1) removes scanner noise first; the Hessian's natural boundary
conditions keep holes and ragged boundaries from biasing it.

Before that, scan defects that cannot survive coarsening are repaired
(:mod:`pipeline.geometry.remeshing.scan_repair`): connected parts under ``min_part_area_share`` of the
area are dropped and boundary loops shorter than ``fill_holes_below`` coarse edge lengths are filled;
the stage notes both, and the coarse mesh keeps the topology of the repaired input. An input whose
walls are thinner than half a coarse edge over most of its area (a hollow 3D-print shell) keeps only
the outer side of its walls (:mod:`pipeline.geometry.remeshing.thin_walls`; ``thin_walls``), and is
repaired again (the holes through its wall are now holes in that side). Last, handles that fit in a ball
``close_handles_below`` coarse edge lengths across (a scan's tunnels through a thin flap) are closed
(:mod:`pipeline.geometry.remeshing.handles`): the coarse mesh could keep them only by folding its faces
over each other, and the stage notes it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import ArtifactSchema, MeshArtifact
from pipeline.config import StageConfig

NAME = "coarsen"
DESCRIPTION = "decimate + isotropic remesh to a clean, well-shaped coarse mesh"
INPUTS = ("input",)

ARTIFACT = ArtifactSchema(
    metrics={"faces": "faces of the coarse mesh", "min_angle_deg": "smallest corner angle",
             "hausdorff_over_diag": "Hausdorff distance to the input (after the scan repairs) over its "
                                    "bounding-box diagonal",
             "holes_filled": "boundary loops filled before coarsening (fill_holes_below)",
             "parts_dropped": "connected parts dropped before coarsening (min_part_area_share)",
             "handles_closed": "handles closed before coarsening (close_handles_below)",
             "thin_wall_share": "area share of the input whose wall is thinner than half a coarse edge "
                                "(a hollow shell or thin plate; probed on a sample of faces)",
             "wall_area_dropped_share": "area share of the input dropped as the inner side of its thin walls "
                                        "(thin_walls: outer)"})


class Presmooth(StageConfig):
    """Optional smoothing flow on the coordinates before coarsening (thesis §6.3.4.1)."""

    energy: Literal["curved_hessian", "hessian", "laplacian"] = "curved_hessian"
    alpha: float = Field(1e-2, gt=0, description="scale-free fidelity weight (relative to the mean edge length h): "
                         "detail shorter than about h·alpha^(-1/4) is smoothed away; smaller smooths more")
    iterations: int = Field(1, ge=1, le=100)


MIN_FACES = 20


class Config(StageConfig):
    target_faces: int | None = Field(3000, ge=MIN_FACES, description="face count to reach (±10 %); below 20 faces "
                                     "a surface has too little room for developable pieces; null (with no "
                                     "target_edge_length): keep the input's resolution, only clean it")
    target_edge_length: float | None = Field(None, gt=0, description="edge length instead of a face count "
                                             "(in input units); overrides target_faces")
    remesh_iterations: int = Field(8, ge=0, le=100, description="isotropic remeshing passes")
    fill_holes_below: float = Field(2.0, ge=0, description="fill the boundary loops whose perimeter is below this "
                                    "many coarse edge lengths (a scan's pinholes; kept, they become needles the "
                                    "flow cannot repair); 0 keeps every hole")
    min_part_area_share: float = Field(1e-3, ge=0, lt=1, description="drop connected parts holding less than this "
                                       "share of the surface area (loose scan debris; the largest part is always "
                                       "kept); 0 keeps every part")
    refine_below_target: bool = Field(True, description="an input with fewer faces than the target is remeshed up "
                                      "to it (isotropic, on its own surface); false: only cleaned")
    close_handles_below: float = Field(2.0, ge=0, description="close the handles that fit in a ball this many "
                                       "coarse edge lengths across (a scan's tunnels through a thin flap, two "
                                       "sheets fused at a point; a ball of radius h holds about 7 coarse faces, a "
                                       "handle needs 14): kept, their faces fold over each other and the flow "
                                       "cannot unfold them; 0 keeps every handle")
    thin_walls: Literal["outer", "keep"] = Field("outer", description="an input whose walls are thinner than half "
                                                 "a coarse edge over most of its area (a hollow 3D-print shell, "
                                                 "a plate modelled with two sides): 'outer' keeps its outer side "
                                                 "only (the coarse mesh cannot hold two sides that close apart: its "
                                                 "faces zig-zag between them); 'keep' keeps both")
    presmooth: Presmooth | None = None



def check_edge_length(V: np.ndarray, F: np.ndarray, length: float) -> None:
    """Refuse an edge length that would leave fewer than MIN_FACES equilateral faces on the surface
    (area / (√3/4 · L²) faces), which would break its topology; the message gives the largest usable L."""
    from pipeline.errors import ConfigError
    from pipeline.geometry.core.quantities import face_areas

    area = float(face_areas(V, F).sum())
    faces = area / (np.sqrt(3.0) / 4.0 * length**2)
    if faces < MIN_FACES:
        longest = np.sqrt(area / (np.sqrt(3.0) / 4.0 * MIN_FACES))
        raise ConfigError(f"coarsen.target_edge_length = {length:g} would leave about {faces:.0f} faces on a surface "
                          f"of area {area:.4g}; use at most {longest:.3g} (input units) or set target_faces.")


def input_signature(src: MeshArtifact) -> tuple:
    """The :func:`~pipeline.geometry.core.topology.topology_signature` of the input mesh: from the
    loading report in its metrics (a mesh read by :func:`pipeline.io.read_mesh` is manifold and
    consistently oriented, and the report counts its boundary loops, genus and components), else
    computed."""
    from pipeline.geometry.core.topology import topology_signature

    m = src.metrics
    if all(k in m for k in ("boundary_loops", "genus", "components")):
        return True, True, int(m["boundary_loops"]), int(m["genus"]), int(m["components"])
    return topology_signature(src.F, len(src.V))


NEEDLE_DEG = 1.0     # coarsening's sliver clean-up removes angles below this where it can
FOLD_DEG = 170.0     # a dihedral angle beyond this folds two faces onto each other


def poor_result_note(V: np.ndarray, F: np.ndarray, info: dict) -> str | None:
    """The note for a coarse mesh the flow cannot work on: faces with an angle below NEEDLE_DEG and
    edges whose dihedral angle |θ| exceeds FOLD_DEG (faces folded onto each other), as decimation
    leaves them where the input's shape or topology (``info``'s genus and boundary loops) does not fit
    into the face count. None when there are neither."""
    from pipeline.geometry.core.quantities import corner_angles, dihedral_angles

    angles = np.degrees(corner_angles(V, F)).min(axis=1)
    needles = int((angles < NEEDLE_DEG).sum())
    theta = np.abs(np.degrees(dihedral_angles(V, F)))
    folds = int(np.sum(theta[np.isfinite(theta)] > FOLD_DEG))
    if not needles and not folds:
        return None
    return (f"the coarse mesh has {needles:,} faces with an angle below {NEEDLE_DEG:g}° (smallest {angles.min():.2g}°) "
            f"and {folds:,} edges folded beyond {FOLD_DEG:g}°: the input (genus {info.get('genus', '?')}, "
            f"{info.get('boundary_loops', '?')} boundary loops) does not fit into {len(F):,} faces; raise "
            "target_faces (parts thinner than a coarse edge, such as thin plates and sharp rims, fold)"
            + ("" if info.get("genus") == 0 and info.get("boundary_loops") == 0
               else ", or close the input's small handles and holes"))


def scan_repairs(V: np.ndarray, F: np.ndarray, config: Config, signature: tuple):
    """The input with its debris parts dropped and its pinholes filled
    (:func:`pipeline.geometry.remeshing.scan_repair.repair_scan`; the coarse edge length from
    ``target_edge_length`` or ``target_faces``). ``signature`` (:func:`input_signature`) skips the
    searches a mesh of one part or without boundary does not need. Returns ``(V', F', report)``."""
    from pipeline.geometry.remeshing.scan_repair import repair_scan

    share = config.min_part_area_share if signature[4] > 1 else 0.0
    holes = config.fill_holes_below if signature[2] > 0 else 0.0
    return repair_scan(V, F, coarse_faces(V, F, config), holes, share)


def coarse_faces(V: np.ndarray, F: np.ndarray, config: Config) -> int:
    """The coarse face count the config asks of ``(V, F)``: from ``target_edge_length`` (the area
    over an equilateral face's), else ``target_faces``, else the input's own."""
    if config.target_edge_length is not None:
        from pipeline.geometry.core.quantities import face_areas

        faces = float(face_areas(V, F).sum()) / (np.sqrt(3.0) / 4.0 * config.target_edge_length ** 2)
    else:
        faces = config.target_faces if config.target_faces is not None else len(F)
    return max(int(round(faces)), 1)


# the sides of a thin wall are split by a sparse eigen-solve over the faces (5 s at 100k faces)
THIN_WALL_MAX_FACES = 500_000


def thin_wall_repair(V: np.ndarray, F: np.ndarray, config: Config, context):
    """The input with the inner side of its thin walls dropped
    (:func:`pipeline.geometry.remeshing.thin_walls.keep_outer_wall`) when ``config.thin_walls`` is
    "outer" and more than THIN_SHARE of its area has a wall thinner than half the coarse edge
    length h (:func:`coarse_faces` faces); the stage notes it. Returns ``(V', F', report)`` with
    ``thin_wall_share`` and ``wall_area_dropped_share``."""
    from pipeline.geometry.remeshing.scan_repair import coarse_edge_length
    from pipeline.geometry.remeshing.thin_walls import THIN_SHARE, keep_outer_wall, thin_wall_share

    h = coarse_edge_length(V, F, coarse_faces(V, F, config))
    share = thin_wall_share(V, F, 0.5 * h)
    report = {"thin_wall_share": share, "wall_area_dropped_share": 0.0}
    if config.thin_walls == "keep" or share <= THIN_SHARE:
        return V, F, report
    if len(F) > THIN_WALL_MAX_FACES:
        context.note(f"the input is thin-walled ({100 * share:.0f} % of its area has a wall thinner than {0.5 * h:.3g}, "
                     f"half a coarse edge), but its {len(F):,} faces are more than the {THIN_WALL_MAX_FACES:,} whose "
                     "sides can be split here; both sides are kept, so the coarse mesh will zig-zag between them: "
                     "decimate the input first, or remove its inner side")
        return V, F, report
    with context.progress(total=1, desc="coarsen: splitting the thin walls", unit="step") as bar:
        V, F, report["wall_area_dropped_share"] = keep_outer_wall(V, F, 0.5 * h)
        bar.update()
    dropped = report["wall_area_dropped_share"]
    if dropped > 0:
        context.note(f"the input is thin-walled: {100 * share:.0f} % of its area has a wall thinner than "
                     f"{0.5 * h:.3g} (half a coarse edge); its inner side ({100 * dropped:.0f} % of the area) was "
                     "dropped so that the coarse mesh follows the outer side; set coarsen.thin_walls: keep to keep "
                     "both sides")
    else:
        context.note(f"the input is thin: {100 * share:.0f} % of its area has a wall thinner than {0.5 * h:.3g} "
                     "(half a coarse edge), but both sides face outwards (a closed plate or sheet), so both are "
                     "kept; the coarse mesh folds across its thin edges unless target_faces is raised")
    return V, F, report


def handle_repair(V: np.ndarray, F: np.ndarray, config: Config, signature: tuple):
    """The input with the handles that fit in a ball ``close_handles_below`` coarse edge lengths h
    across closed (:func:`pipeline.geometry.remeshing.handles.close_small_handles`, radius half of
    that; h at :func:`coarse_faces` faces); ``signature`` (the input's
    :func:`~pipeline.geometry.core.topology.topology_signature`) skips the search on genus 0.
    Returns ``(V', F', report)`` with ``handles_closed`` and ``handle_size_max_closed`` (the largest
    closed patch's diameter, in h; 0 when none)."""
    from pipeline.geometry.remeshing.handles import close_small_handles
    from pipeline.geometry.remeshing.scan_repair import coarse_edge_length

    report = {"handles_closed": 0, "handle_size_max_closed": 0.0}
    if config.close_handles_below <= 0 or signature[3] <= 0:
        return V, F, report
    h = coarse_edge_length(V, F, coarse_faces(V, F, config))
    V, F, closed = close_small_handles(V, F, 0.5 * config.close_handles_below * h, signature)
    report.update(handles_closed=closed["handles_closed"],
                  handle_size_max_closed=2 * closed["handle_radius_max_closed"] / h)
    return V, F, report


def repair_note(report: dict) -> str:
    """The note telling the user what :func:`scan_repairs` changed and how to keep it."""
    said = []
    if report["parts_dropped"]:
        k = report["parts_dropped"]
        said.append(f"dropped {k:,} loose part{'s' if k != 1 else ''} holding "
                    f"{100 * report['part_area_dropped_share']:.2g} % of the area (min_part_area_share)")
    if report["holes_filled"]:
        k = report["holes_filled"]
        said.append(f"filled {k:,} hole{'s' if k != 1 else ''} up to {report['hole_perimeter_max_filled']:.2g} coarse edge "
                    "lengths around (fill_holes_below)")
    return ("the input was repaired before coarsening: " + "; ".join(said) +
            ". At the coarse size they would be needles the flow cannot remove; set the named coarsen option to 0 "
            "to keep them")


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Coarsen ``inputs['input']`` (optionally pre-smoothed) to the configured target; metrics: face
    counts, corner-angle quality, Hausdorff distance to the input over its bounding-box diagonal and
    boundary loops before and after."""
    from pipeline.geometry.core.mesh import Mesh
    from pipeline.geometry.core.quantities import angle_statistics
    from pipeline.geometry.core.topology import topology_signature
    from pipeline.geometry.remeshing.coarsen import coarsen_mesh, hausdorff_to_dense

    src = inputs["input"]
    V, F = np.asarray(src.V), np.asarray(src.F)
    if config.target_edge_length is not None:
        check_edge_length(V, F, config.target_edge_length)
    signature = input_signature(src)
    V, F, repaired = scan_repairs(V, F, config, signature)
    V, F, walls = thin_wall_repair(V, F, config, context)
    if walls["wall_area_dropped_share"] > 0:   # the outer side alone: its new holes and scraps
        V, F, again = scan_repairs(V, F, config, topology_signature(F, len(V)))
        for key in ("parts_dropped", "holes_filled"):
            repaired[key] += again[key]
        repaired["part_area_dropped_share"] += again["part_area_dropped_share"] * (1 - walls["wall_area_dropped_share"])
        repaired["hole_perimeter_max_filled"] = max(repaired["hole_perimeter_max_filled"],
                                                    again["hole_perimeter_max_filled"])
    if repaired["parts_dropped"] or repaired["holes_filled"]:
        context.note(repair_note(repaired))
    if repaired["parts_dropped"] or repaired["holes_filled"] or walls["wall_area_dropped_share"] > 0:
        signature = topology_signature(F, len(V))
    V, F, handles = handle_repair(V, F, config, signature)
    if handles["handles_closed"]:
        k, it = handles["handles_closed"], "it" if handles["handles_closed"] == 1 else "them"
        context.note(f"closed {k:,} handle{'s' if k != 1 else ''} of the input up to "
                     f"{handles['handle_size_max_closed']:.2g} coarse edge lengths across before coarsening "
                     f"(close_handles_below): the coarse mesh could keep {it} only with faces folded over each "
                     f"other; set coarsen.close_handles_below: 0 to keep {it}")
        signature = topology_signature(F, len(V))
    with context.progress(total=2, desc="coarsen", unit="step") as bar:
        if config.presmooth is not None:
            from pipeline.geometry.operators.smoothing import smooth_surface

            bar.set_description(f"coarsen: presmooth ({config.presmooth.energy})")
            V = smooth_surface(V, F, config.presmooth.energy, config.presmooth.alpha, config.presmooth.iterations)
        bar.update()
        bar.set_description("coarsen: decimate + remesh")
        target = config.target_faces if config.target_faces is not None else len(F)
        Vc, Fc, info = coarsen_mesh(V, F, target_faces=target, target_edge_length=config.target_edge_length,
                                    iterations=config.remesh_iterations, signature=signature,
                                    progress=lambda what: bar.set_description(f"coarsen: {what}"),
                                    refine_below_target=config.refine_below_target)
        bar.update()
    if info.get("method") == "refine+remesh":
        context.note(f"the input has {len(F):,} faces, fewer than the {info['target_faces']:,} asked for, so it was "
                     "remeshed up to them on its own surface (refine_below_target: false keeps its triangles)")
    elif config.target_edge_length is None and config.target_faces is not None and len(F) <= config.target_faces:
        context.note(f"the input has {len(F):,} faces, no more than target_faces = {config.target_faces:,}, so it "
                     "was only cleaned (refine_below_target: true with remesh_iterations > 0 remeshes up to the target)")
    elif config.target_edge_length is not None and info.get("method") == "clean_only":
        context.note(f"the input has {len(F):,} faces, no more than the {info['target_faces']:,} that "
                     f"target_edge_length = {config.target_edge_length:g} asks for, so it was only cleaned "
                     "(refine_below_target: true with remesh_iterations > 0 remeshes up to the target)")
    note = poor_result_note(Vc, Fc, info)
    if note:
        context.note(note)
    mesh_out = Mesh(Vc, Fc)
    stats = angle_statistics(Vc, Fc)
    diag = float(np.linalg.norm(src.V.max(axis=0) - src.V.min(axis=0)))
    metrics = {
        "faces_in": len(src.F), "faces": len(Fc), "vertices": len(Vc),
        "min_angle_deg": stats["min"], "mean_angle_deg": stats["mean"], "share_30_90": stats["share_30_90"],
        "hausdorff_over_diag": hausdorff_to_dense(V, F, Vc, Fc) / diag,
        "boundary_loops_in": signature[2], "boundary_loops": len(mesh_out.boundary_loops),
        **repaired, **walls, **handles,
    }
    info_json = {k: v for k, v in info.items() if isinstance(v, (int, float, str, bool))}
    return MeshArtifact(V=Vc, F=Fc, metrics=metrics, info=info_json)


def preview(artifact: MeshArtifact, path: Path) -> None:
    from pipeline.reports.preview import render_mesh

    m = artifact.metrics
    render_mesh(artifact.V, artifact.F, path,
                title=f"coarsen: {int(m['faces'])} faces, min angle {m['min_angle_deg']:.1f}°, "
                      f"Hausdorff {100 * m['hausdorff_over_diag']:.2f} % of diag")
