"""develop: flow the mesh to a nearby piecewise developable mesh (thesis §7.2–7.3).

``run`` scales the coarse mesh to unit bounding-box diagonal (the energies are scale-invariant, so
step sizes and tolerances mean the same on every mesh), runs the flow
(:func:`pipeline.geometry.developable.flow.flow`), scales the result back to the input's units and
measures it (:mod:`pipeline.geometry.developable.metrics`).

The config is a schedule of ``rounds``; each minimises one discrete developability energy (§7.2,
appendix C) with one optimiser (§7.3.1) until its ``stop`` rule holds, optionally after a 4-1
midpoint subdivision (§7.3.2: flow coarse first, then refine); ``auto_subdivide`` repeats the last
round on subdivided meshes up to ``max_faces``. After every step, triangles with corners below
``min_angle_deg`` are repaired (§7.3.1, Figure 7.14). Beyond the thesis: an orientation penalty
and a per-step face-turn guard (the covariance energies do not see a face flip), a two-sided
fidelity pull beyond a tolerance (smaller where the input is already developable), a defect penalty
for polishing rounds with seams exempt, the hinge finish (``hinge_*``: the stars off the seams made
hinges and flat together; the seams' nearly flat vertices pulled flat; the vertices it cannot
finish released as cones, then more steps) and a least-motion snap of the nearly flat vertices
onto K = 0 with the seams left free (``snap_*``, ``seam_min_size``). Why each exists and what it
measured: docs/decisions.md, Develop.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, get_args

import numpy as np
from pydantic import Field

from pipeline.artifacts import ArtifactSchema, MeshArtifact, array, vertex
from pipeline.config import StageConfig

NAME = "develop"
DESCRIPTION = "gradient flow of a developability energy, with remeshing and 4-1 subdivision"
INPUTS = ("coarsen",)

ARTIFACT = ArtifactSchema(
    vertex_fields=(
        vertex("energy", "float64", (), "per-vertex developability energy of the final round's energy"),
        vertex("ruling", "float64", (3,), "ruling direction (unit, sign arbitrary) from the normal covariance"),
    ),
    arrays=(array("history", "float64", ("h", 5), "per flow step: round, iteration, energy, |g|/sqrt(n), faces"),),
    metrics={"daf": "area share of interior vertices with |K| < 1e-3",
             "hinge_daf": "area share of interior vertices that are flat (|K| < 1e-3) and hinged (their face "
                          "normals within 1e-4 (squared RMS) of a great circle, Theorem 7.1)",
             "presnap_daf": "DAF before the final snap (after the polishing rounds or the hinge finish)",
             "presnap_hinge_daf": "hinge-DAF before the final snap",
             "hausdorff_over_diag": "Hausdorff distance to the stage input over its bounding-box diagonal",
             "min_angle_deg": "smallest corner angle", "faces": "faces of the developed mesh",
             "kept_developable_share": "area share of the input held closer than the fidelity band by "
                                       "fidelity_keep_developable (already developable)"})

EnergyName = Literal["comb", "comb_max", "cov", "cov_max", "cov_enhanced", "cov_enhanced_max"]
ALL_ENERGIES = get_args(EnergyName)


class StopRule(StageConfig):
    """Stop a round when the energy stalls or the gradient is small (the reference had no rule)."""

    window: int = Field(20, ge=1, description="iterations over which the relative decrease is measured")
    relative_decrease: float = Field(1e-3, ge=0, description="stop when the descent the optimiser's steps made "
                                     "over the last window iterations is below this times E (remeshing jumps "
                                     "of E do not count)")
    gradient_tolerance: float = Field(1e-6, ge=0, description="stop when |g| / sqrt(n) < this (unit-diagonal scale)")


class Round(StageConfig):
    """One round of the schedule: an energy (§7.2) minimised by an optimiser (§7.3.1), optionally on
    the 4-1 subdivided mesh (§7.3.2) and with the defect penalty (a polishing round)."""

    method: Literal["flow", "thinning"] = Field("flow", description="flow: minimise the energy with the optimiser; "
                                                "thinning: Gauss image thinning (each star's normals pulled onto "
                                                "their best-fit great circle, positions by sparse least squares)")
    thinning_radius_deg: float = Field(20.0, gt=0, le=90, description="thinning: a face normal is pulled onto a "
                                       "vertex's great circle only within this angle of it (creases keep theirs)")
    thinning_proximity: float = Field(1.0, gt=0, description="thinning: weight of the least-motion term of each "
                                      "step (relative; larger is slower and closer)")
    energy: EnergyName = "cov"
    optimizer: Literal["fixed", "backtracking", "lbfgs"] = "lbfgs"
    max_iterations: int = Field(300, ge=0)
    step: float = Field(1e-3, gt=0, description="fixed optimiser: distance the furthest-moving vertex travels per step (unit-diagonal scale)")
    subdivide_before: bool = Field(False, description="4-1 subdivide the mesh before this round")
    energy_weight: float = Field(1.0, ge=0, description="weight of the developability energy (0 with a "
                                 "defect_weight: a polishing round that only snaps nearly flat vertices)")
    defect_weight: float = Field(0.0, ge=0, description="weight of Σ min(K², cutoff²): pulls nearly "
                                 "developable vertices to zero angle defect, leaves seams alone (0: off)")
    defect_cutoff: float = Field(1e-2, gt=0, description="|K| (rad) above which a vertex counts as seam/cone")
    defect_smoothing: float = Field(0.0, ge=0, description="δ > 0: the penalty is the smoothed |K| "
                                    "(√(K²+δ²) − δ, L1-like) instead of K²")
    seam_energy: float = Field(0.0, ge=0, description="with a defect_weight: vertices whose per-vertex "
                               "energy (this round's) is at least this at the start of the round are seams, "
                               "exempt from the defect penalty; 0: every interior vertex is penalised")
    seam_defect: float = Field(0.0, ge=0, description="with seam_energy: vertices with |K| at least this (rad) "
                               "are seams too (spikes: large Gauss image, small covariance energy); 0: off")
    stop: StopRule = StopRule()


class Config(StageConfig):
    """The schedule, the repair threshold, the penalties and fidelity pull, and the snap finish."""

    rounds: list[Round] = Field(default_factory=lambda: [Round()], min_length=1)
    auto_subdivide: bool = Field(False, description="after a round converges, subdivide and run it again "
                                 "while the mesh stays under max_faces")
    max_faces: int = Field(8000, gt=0, description="auto_subdivide never goes above this face count")
    min_angle_deg: float = Field(3.0, ge=0, lt=30, description="every corner angle is at least this at the end")
    fidelity: float = Field(0.0, ge=0, description="weight of the pull towards the stage input surface (0: off)")
    fidelity_tolerance: float = Field(0.0, ge=0, description="distances below this (fraction of the "
                                      "bounding-box diagonal) are free: the pull only acts beyond it")
    fidelity_keep_developable: bool = Field(True, description="a smaller free band where the input is already "
                                            "developable: none in flat, hinged regions (e.g. a box's faces), "
                                            "the triangulation's own sagitta on developable surfaces whose "
                                            "stars are not hinges (e.g. a cylinder): the flow does not crumple them")
    snap_cutoff: float = Field(0.0, ge=0, description="after the flow, project vertices with |K| below this "
                               "(rad) onto K = 0 with least motion (Gauss–Newton); 0: off")
    snap_iterations: int = Field(8, ge=0, description="Gauss–Newton iterations of the snap")
    snap_seam_energy: float = Field(0.0, ge=0, description="vertices whose final-round energy is at least "
                                    "this are seams: never snapped, they take up the curvature (0: off)")
    snap_seam_defect: float = Field(0.0, ge=0, description="with snap_seam_energy: vertices with |K| at least "
                                    "this (rad) are seams too; 0: off")
    seam_min_size: int = Field(1, ge=1, description="seam sets (see seam_energy) keep only connected groups of at "
                               "least this many vertices: smaller ones would end as isolated cones")
    seam_thinning: bool = Field(False, description="thin the seam sets to curves one vertex wide (weakest "
                                "energy peeled first, connectivity and curve ends kept), so the curvature "
                                "ends on thin curves and the cut follows them instead of zigzagging across a band")
    snap_max_move: float = Field(0.005, gt=0, description="no vertex moves further than this in the snap "
                                 "(fraction of the bounding-box diagonal); constraints that need more are released")
    fidelity_refresh: int = Field(10, ge=1, description="steps between closest-point updates of the pull")
    orientation_weight: float = Field(1.0, ge=0, description="weight of the penalty on face normals turning "
                                      "more than orientation_limit_deg from the input's normal (0: off)")
    orientation_limit_deg: float = Field(60.0, gt=0, lt=180, description="free rotation of a face normal "
                                         "from its reference (the input's normal, carried through subdivision "
                                         "and repair) before the penalty starts")
    max_face_turn_deg: float = Field(45.0, gt=0, le=180, description="a step may turn no face normal by more "
                                     "than this (the line searches' guard); 180 disables the test")
    finish: Literal["snap", "hinge", "none"] = Field("snap", description="after the rounds: snap (nearly flat "
                                                     "vertices onto K = 0 by least motion), hinge (first make the "
                                                     "vertices off the seams hinges and flat together: Levenberg–"
                                                     "Marquardt on the star-plane residuals and K; then the snap) or "
                                                     "none; both leave the seams (snap_seam_energy, snap_seam_defect) free")
    hinge_iterations: int = Field(200, ge=0, description="hinge finish: Levenberg–Marquardt steps")
    hinge_defect_weight: float = Field(30.0, ge=0, description="hinge finish: weight ρ of Σ K² against the "
                                       "hinge residuals Σ w (u·N)²")
    hinge_cg_iterations: int = Field(30, ge=1, description="hinge finish: conjugate-gradient iterations per step "
                                     "(an inexact solve damps the step: 30 does better than 60 or 100)")
    hinge_ruling_flips: bool = Field(False, description="hinge finish: first flip the edges off the seams whose "
                                     "quad's other diagonal runs closer to the ruling direction (a hinge needs "
                                     "edges along its ruling, Lemma 7.1)")
    hinge_flat_seam_cutoff: float = Field(0.0, ge=0, description="hinge finish: seam vertices with |K| below this "
                                          "(rad) are pulled to K = 0 as well (flat points of a crease, not hinges), "
                                          "so a seam's curvature gathers on its cones; 0: off")
    hinge_release_iterations: int = Field(0, ge=0, description="hinge finish: after its hinge_iterations steps, the "
                                          "vertices it could not make flat and hinged that are the worst of their "
                                          "such neighbours become seam vertices (new cones), and this many more "
                                          "steps follow; 0: no release")


#: the flow's limit: a 4-1 subdivision quadruples the faces, and at this size one run takes minutes
MAX_FLOW_FACES = 200_000


def flow_faces_estimate(coarse_faces: int, config: Config) -> int:
    """Faces the schedule reaches from ``coarse_faces``: ×4 per ``subdivide_before`` round; with
    ``auto_subdivide`` the last round repeats on ×4 meshes while they stay under ``max_faces``."""
    faces = coarse_faces * 4 ** sum(r.subdivide_before for r in config.rounds)
    if config.auto_subdivide:
        while 4 * faces <= config.max_faces:
            faces *= 4
    return faces


def check_run(stages) -> None:
    """Before any stage runs: refuse a schedule that would subdivide the coarse mesh (coarsen's
    ``target_faces``) past MAX_FLOW_FACES, with the numbers and the fix (a ConfigError)."""
    from pipeline.errors import ConfigError

    config, coarse = stages["develop"], stages["coarsen"].target_faces if "coarsen" in stages else None
    if coarse is None or getattr(stages["coarsen"], "target_edge_length", None) is not None:
        return  # the coarse size is known only once the mesh is read: run() checks it then
    faces = flow_faces_estimate(coarse, config)
    if faces > MAX_FLOW_FACES:
        k = sum(r.subdivide_before for r in config.rounds)
        raise ConfigError(f"develop: the schedule subdivides {k} times, so {coarse:,} coarse faces would become "
                          f"about {faces:,} (the flow's limit is {MAX_FLOW_FACES:,}); use fewer subdivide_before "
                          "rounds or a smaller coarsen.target_faces.")


def rounds_without_a_step(history: np.ndarray, n_rounds: int) -> list[int]:
    """Rounds (0-based) of the schedule in which the flow accepted no step: ``history`` holds one row
    (round, iteration, energy, |g|/√n, faces) per accepted step (:func:`~pipeline.geometry.developable.flow.flow`)."""
    steps = np.bincount(np.asarray(history, dtype=float).reshape(-1, 5)[:, 0].astype(np.int64), minlength=n_rounds)
    return [int(r) for r in np.flatnonzero(steps[:n_rounds] == 0)]


def stuck_flow_note(stuck: list[int], stops: list[str], n_rounds: int, V0: np.ndarray, F0: np.ndarray,
                    min_angle_deg: float) -> str | None:
    """The note for rounds that stopped without a single step because no step lowered the energy
    (stop reason "no_descent"; a round that starts converged is fine) on a coarse mesh ``(V0, F0)`` with
    faces below ``min_angle_deg``: the surface was then hardly developed, because the coarse mesh is too
    poor to move (needles, folds). None when every round moved, or when the coarse mesh has no such
    faces (an input that is developable already gives no descent either)."""
    from pipeline.geometry.core.quantities import corner_angles

    bad = [r for r in stuck if r < len(stops) and stops[r] == "no_descent"]
    if not bad:
        return None
    angles = np.degrees(corner_angles(V0, F0)).min(axis=1)
    thin = int((angles < min_angle_deg).sum())
    if not thin:
        return None
    which = (f"round {bad[0] + 1}" if len(bad) == 1 else
             "rounds " + ", ".join(str(r + 1) for r in bad[:-1]) + f" and {bad[-1] + 1}")
    return (f"{which} of {n_rounds} found no step that lowers the energy from its start, so the surface is "
            f"hardly developed there; the coarse mesh has {thin:,} faces with an angle below min_angle_deg = "
            f"{min_angle_deg:g}° (smallest {angles.min():.2g}°): raise coarsen.target_faces or repair the input")


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    """Flow the coarse mesh on a unit-diagonal copy, scale it back, measure it; the artifact carries
    the final round's per-vertex energy, the ruling directions and the flow's history."""
    from pipeline.geometry.core.distance import MeshDistance, hausdorff_distance
    from pipeline.geometry.core.quantities import angle_statistics, vertex_areas
    from pipeline.geometry.developable import metrics as measure
    from pipeline.geometry.developable.energies import energy, ruling_directions, star_topology
    from pipeline.geometry.developable.flow import flow
    from pipeline.geometry.developable.hinge import hinge_daf

    src = inputs["coarsen"]
    V0, F0 = np.asarray(src.V), np.asarray(src.F)
    if flow_faces_estimate(len(F0), config) > MAX_FLOW_FACES:
        from pipeline.errors import ConfigError

        raise ConfigError(f"develop: the schedule would subdivide the {len(F0):,} coarse faces to about "
                          f"{flow_faces_estimate(len(F0), config):,} (the flow's limit is {MAX_FLOW_FACES:,}); "
                          "use fewer subdivide_before rounds or a smaller coarsen target.")
    lo, hi = V0.min(axis=0), V0.max(axis=0)
    center, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    X = (V0 - center) / diag
    total = sum(r.max_iterations for r in config.rounds) * (4 if config.auto_subdivide else 1)
    if config.finish == "hinge":
        total += config.hinge_iterations + config.hinge_release_iterations
    with context.progress(total=total, desc="flow", unit="step") as bar:
        Xd, Fd, history, info = flow(X, F0, config, bar)
    Vd = Xd * diag + center
    ran = len(info["stop"])   # rounds run (auto_subdivide repeats the last one)
    note = stuck_flow_note(rounds_without_a_step(history, ran), info["stop"], ran, V0, F0, config.min_angle_deg)
    if note:
        context.note(note)
    why = info.pop("hinge_undone_why", None)
    if why:
        context.note(f"the hinge finish was undone ({why}): it would have left the surface less "
                     "developable than the flow did; the flow did not develop this surface far enough for it "
                     "(see the notes on the coarse mesh, if any)")

    # measure: the flow's counters, the energies, DAF and where the curvature sits, distance to the input
    last = config.rounds[-1].energy
    topo = star_topology(Fd, len(Vd))
    metrics = {"faces_in": len(F0), "faces": len(Fd), "steps": info["steps"],
               "evaluations": info["evaluations"], "repairs": info["repairs"]}
    metrics.update({k: v for k, v in info.items() if k.startswith(("snap_", "hinge_")) or k == "seam_vertices"})
    metrics.update({f"start_{k}": v for k, v in measure.energy_totals(X, F0).items()})
    metrics.update({f"end_{k}": v for k, v in measure.energy_totals(Xd, Fd).items()})
    metrics.update(measure.developability_metrics(Vd, Fd))
    metrics.update(measure.seam_metrics(Vd, Fd))
    metrics["flat_hinge_fraction"] = measure.flat_hinge_fraction(Xd, Fd, topo)
    metrics["hinge_daf"] = hinge_daf(Xd, Fd)
    # what each step did: after the last pure-flow round (no defect penalty), and after the polish
    # or the hinge finish (before the snap)
    for key, label in (("flow", "flow"), ("polished", "presnap")):
        if key in info:
            Xs, Fs = info.pop(key)
            metrics.update(measure.step_metrics(label, Xs, Fs))
            if key == "flow":
                metrics["flow_cov"] = measure.energy_total("cov", Xs, Fs)
    dist = MeshDistance(V0, F0)
    metrics["hausdorff_over_diag"] = hausdorff_distance(V0, F0, Vd, Fd) / diag
    metrics["mean_distance_over_diag"] = float(dist.query(Vd)[1].mean() / diag)
    metrics["min_angle_deg"] = angle_statistics(Vd, Fd)["min"]
    kept = info.pop("held")
    A0 = vertex_areas(X, F0, kind="barycentric")
    metrics["kept_developable_share"] = float(A0[kept].sum() / A0.sum())
    if kept.any():
        context.note(f"{100 * metrics['kept_developable_share']:.0f} % of the input is already developable and was "
                     "held close to it (fidelity_keep_developable: false gives the flow the whole band there)")
    metrics.update(measure.orientation_metrics(V0, F0, Vd, Fd, dist, info["face_references"]))

    fields = {"energy": energy(last, Xd, Fd, topo)[0], "ruling": ruling_directions(Vd, Fd)}
    return MeshArtifact(V=Vd, F=Fd, vertex_fields=fields, arrays={"history": history}, metrics=metrics,
                        info={"final_energy": last, "round_stop": info["stop"]})


def preview(artifact: MeshArtifact, path: Path) -> None:
    """Two views side by side: faces coloured by log10 |angle defect| and by log10 of the final
    round's per-vertex energy (seams light up in both; flat regions are dark)."""
    import tempfile

    from PIL import Image

    from pipeline.geometry.core.quantities import angle_defect
    from pipeline.reports.preview import render_mesh

    V, F, m = artifact.V, artifact.F, artifact.metrics
    K = np.abs(angle_defect(V, F))
    E = np.asarray(artifact.vertex_fields["energy"])
    title = (f"{int(m['faces'])} faces, DAF {m['daf']:.2f}, Hausdorff {100 * m['hausdorff_over_diag']:.2f} %, "
             f"min angle {m['min_angle_deg']:.1f}°")
    if "seam_curve_fraction" in m:
        title += (f"\ncurved vertices {int(m['curved_vertices'])}: {100 * m['seam_curve_fraction']:.0f} % on curves, "
                  f"{100 * m['isolated_fraction']:.0f} % isolated")
    with tempfile.TemporaryDirectory() as tmp:
        a, b = Path(tmp) / "defect.png", Path(tmp) / "energy.png"
        render_mesh(V, F, a, face_values=np.log10(K[F].mean(axis=1) + 1e-6), cmap="magma",
                    colorbar_label="log10 |angle defect|", title=f"develop: {title}")
        render_mesh(V, F, b, face_values=np.log10(E[F].mean(axis=1) + 1e-8), cmap="viridis",
                    colorbar_label=f"log10 {artifact.info.get('final_energy', 'energy')} energy",
                    title="energy of the final round")
        ia, ib = Image.open(a).convert("RGB"), Image.open(b).convert("RGB")
        out = Image.new("RGB", (ia.width + ib.width, max(ia.height, ib.height)), "white")
        out.paste(ia, (0, 0))
        out.paste(ib, (ia.width, 0))
        out.save(path)


def figures(artifact: MeshArtifact, folder: Path) -> list[tuple[str, str]]:
    """The run report's pictures of this stage, drawn into ``folder``: the flow's energy and gradient
    norm per iteration over all rounds. Returns ``[(title, file name relative to folder)]``."""
    from pipeline.reports.plots import plot_history

    plot_history(artifact.arrays["history"], folder / "energy.png", title="develop: energy history")
    return [("Develop energy history", "energy.png")]
