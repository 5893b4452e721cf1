"""develop: flow the mesh to a nearby piecewise developable mesh (thesis §7.2–7.3).

A schedule of rounds; each round minimises one discrete developability energy (§7.2, appendix C)
with one optimiser (§7.3.1) until a stopping rule holds, optionally after a 4-1 midpoint
subdivision (§7.3.2: seams are regularised by flowing coarse first, then refining). After every step,
triangles with small angles are repaired (§7.3.1, Figure 7.14: flip caps, collapse needles), which
resets the optimiser's memory. The flow runs on a copy scaled to unit bounding-box diagonal (the
energies are scale-invariant, so step sizes and tolerances mean the same on every mesh) and the
result is scaled back to the input's units.

Beyond the thesis (each measured on spot/bunny at ~6k faces, see benchmarks/bench_develop.py):

* Orientation penalty + step guard: the covariance energies see N_f only through N_f N_fᵀ, so
  flipping a face is free and the plain flow turned 100–230 faces inside out (ear tips, base
  holes). A quadratic penalty on normals leaving a 60° cone around the input normal (carried
  through subdivision and remeshing) and a line-search guard (no face turns > 45° in one step)
  bring that to 0.
* Stopping rule on the optimiser's own descent over a window, not on E[k−w] − E[k]: remeshing
  jumps of the energy (up or down) stopped rounds after ~20 of 200 iterations.
* The paper's flow alone (pure cov rounds) leaves the developable pieces at |K| ~ 1e-3..1e-2: its
  gradient fades with the width of the Gauss image, so on spot/bunny at ~6k faces only 49–57 % of
  the area reaches |K| < 1e-3 (``flow_daf`` in the manifest), while the curvature already sits on
  seam curves (96 % of the curved vertices have ≥ 2 curved neighbours).
* Seam-aware finish: the seams are fixed from the flowed mesh — vertices whose cov energy is
  ≥ ``seam_energy`` or |K| ≥ ``seam_defect`` (spikes), in edge-connected groups of ≥
  ``seam_min_size`` — and kept out of (i) a polishing round that adds a smoothed |K| penalty
  (√(K²+δ²) − δ, L1-like: it keeps pulling where K² fades) on every other vertex, and (ii) a
  final Gauss–Newton snap of every other vertex onto K = 0 with least motion (``presnap_daf``
  is measured between the two). The curvature (Gauss–Bonnet) then moves onto the seam curves.
  The earlier finish — a truncated Σ min(K², τ²) polish and a snap of every vertex with
  |K| < 0.01 — penalised curvature *everywhere* below τ, which is cheapest when it gathers on a
  few vertices: it reached DAF 0.90–0.91 on spot/bunny but with 15 % of the curved vertices
  isolated cones carrying 9–12 % of |K| (``isolated_fraction``, ``isolated_K_fraction``), 55–60 %
  on curves, ~100 curved components (on the design cage: 108 cones, none on a curve). The
  seam-aware finish reaches DAF 0.88 on both with 0–0.2 % isolated, 85–86 % on curves, 29–32
  components (design cage: DAF 0.94, 98 % on 6 curves). Numbers: benchmarks/bench_develop.py.
  The snap keeps the full minimum angle as its floor (the old finish used half and repaired
  between passes; those repairs folded 3 bunny edges over) and retries a pass stopped short of
  K = 0 by its iteration cap. A motion budget shared by the passes (Hausdorff 1.8 instead of
  2.0–2.3 %) left the spot snap unfinished (DAF 0.82) and was not kept.
* Honest limits: a snapped vertex has K = 0 but need not be a hinge (a slightly crumpled flat
  star): ``flat_hinge_fraction`` (share of the |K| < 1e-3 vertices whose cov energy is < 1e-3)
  is 0.5–0.6, as with the old finish (0.45–0.62), and the end cov energy (24–47) is above the
  pure flow's (9–12) and the old finish's (17–27): the snap bends the stars it flattens. The
  cut stage picks its terminals by energy, so these slightly crumpled flat vertices still count
  (spot: 678 terminals for 464 curved vertices). Tried and dropped: a Levenberg–Marquardt
  projection onto exact hinges, an L1 penalty on the Gauss-image width, a weighted snap that
  moves the seams more, and alternating cov steps with re-snaps (spot cov 47 -> 36, terminals
  678 -> 605 for +14 s, no effect on bunny) — slow or no better within the time budget.
* Two-sided fidelity beyond a tolerance (off by default): only distances above δ are pulled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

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
             "hausdorff_over_diag": "Hausdorff distance to the stage input over its bounding-box diagonal",
             "min_angle_deg": "smallest corner angle", "faces": "faces of the developed mesh"})

EnergyName = Literal["comb", "comb_max", "cov", "cov_max", "cov_enhanced", "cov_enhanced_max"]
ALL_ENERGIES = ("comb", "comb_max", "cov", "cov_max", "cov_enhanced", "cov_enhanced_max")


class StopRule(StageConfig):
    """Stop a round when the energy stalls or the gradient is small (the reference had no rule)."""

    window: int = Field(20, ge=1, description="iterations over which the relative decrease is measured")
    relative_decrease: float = Field(1e-3, ge=0, description="stop when (E[k-window] - E[k]) / E[k-window] < this")
    gradient_tolerance: float = Field(1e-6, ge=0, description="stop when |g| / sqrt(n) < this (unit-diagonal scale)")


class Round(StageConfig):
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
    rounds: list[Round] = Field(default_factory=lambda: [Round()], min_length=1)
    auto_subdivide: bool = Field(False, description="after a round converges, subdivide and run it again "
                                 "while the mesh stays under max_faces")
    max_faces: int = Field(8000, gt=0, description="auto_subdivide never goes above this face count")
    min_angle_deg: float = Field(3.0, ge=0, lt=30, description="every corner angle is at least this at the end")
    fidelity: float = Field(0.0, ge=0, description="weight of the pull towards the stage input surface (0: off)")
    fidelity_tolerance: float = Field(0.0, ge=0, description="distances below this (fraction of the "
                                      "bounding-box diagonal) are free: the pull only acts beyond it")
    snap_cutoff: float = Field(0.0, ge=0, description="after the flow, project vertices with |K| below this "
                               "(rad) onto K = 0 with least motion (Gauss–Newton); 0: off")
    snap_iterations: int = Field(8, ge=0, description="Gauss–Newton iterations of the snap")
    snap_seam_energy: float = Field(0.0, ge=0, description="vertices whose final-round energy is at least "
                                    "this are seams: never snapped, they take up the curvature (0: off)")
    snap_seam_defect: float = Field(0.0, ge=0, description="with snap_seam_energy: vertices with |K| at least "
                                    "this (rad) are seams too; 0: off")
    seam_min_size: int = Field(1, ge=1, description="seam sets (see seam_energy) keep only connected groups of at "
                               "least this many vertices: smaller ones would end as isolated cones")
    snap_max_move: float = Field(0.005, gt=0, description="no vertex moves further than this in the snap "
                                 "(fraction of the bounding-box diagonal); constraints that need more are released")
    fidelity_refresh: int = Field(10, ge=1, description="steps between closest-point updates of the pull")
    orientation_weight: float = Field(1.0, ge=0, description="weight of the penalty on face normals turning "
                                      "more than orientation_limit_deg from the input's normal (0: off)")
    orientation_limit_deg: float = Field(60.0, gt=0, lt=180, description="free rotation of a face normal "
                                         "against the nearest input face before the penalty starts")
    max_face_turn_deg: float = Field(45.0, gt=0, le=180, description="a step may turn no face normal by more "
                                     "than this, nor fold an edge over (>150°); 180 disables the face test")


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.developable.energies import energy, ruling_directions, star_topology
    from pipeline.geometry.developable.flow import flow
    from pipeline.geometry.developable.metrics import (developability_metrics, energy_totals, energy_totals_one,
                                                        orientation_metrics, seam_metrics)
    from pipeline.geometry.core.distance import MeshDistance, hausdorff_distance
    from pipeline.geometry.core.topology import boundary_vertex_mask
    from pipeline.geometry.core.quantities import angle_defect, angle_statistics

    src = inputs["coarsen"]
    V0, F0 = np.asarray(src.V), np.asarray(src.F)
    lo, hi = V0.min(axis=0), V0.max(axis=0)
    center, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    X = (V0 - center) / diag
    total = sum(r.max_iterations for r in config.rounds) * (4 if config.auto_subdivide else 1)
    with context.progress(total=total, desc="flow", unit="step") as bar:
        Xd, Fd, history, info = flow(X, F0, config, bar)
    Vd = Xd * diag + center
    last = config.rounds[-1].energy
    topo = star_topology(Fd, len(Vd))
    E_final = energy(last, Xd, Fd, topo)[0]
    metrics = {"faces_in": len(F0), "faces": len(Fd), "steps": info["steps"],
               "evaluations": info["evaluations"], "repairs": info["repairs"]}
    metrics.update({k: v for k, v in info.items() if k.startswith("snap_") or k == "seam_vertices"})
    metrics.update({f"start_{k}": v for k, v in energy_totals(X, F0).items()})
    metrics.update({f"end_{k}": v for k, v in energy_totals(Xd, Fd).items()})
    metrics.update(developability_metrics(Vd, Fd))
    metrics.update(seam_metrics(Vd, Fd))
    # a vertex with K = 0 need not be a hinge (a crumpled flat star): the share that is one
    lam = energy("cov", Xd, Fd, topo)[0]
    flat = np.abs(angle_defect(Xd, Fd)) < 1e-3
    flat &= ~boundary_vertex_mask(Fd, len(Xd))
    metrics["flat_hinge_fraction"] = float(np.mean(lam[flat] < 1e-3)) if flat.any() else 1.0
    # what each step did: DAF after the last pure-flow round (no defect penalty) and before the snap
    for key, label in (("flow", "flow"), ("polished", "presnap")):
        if key in info:
            Xs, Fs = info.pop(key)
            dm = developability_metrics(Xs, Fs)
            metrics[f"{label}_daf"] = dm["daf"]
            metrics[f"{label}_vertex_fraction_K_1e-2"] = dm["vertex_fraction_K_1e-2"]
            metrics[f"{label}_seam_curve_fraction"] = seam_metrics(Xs, Fs)["seam_curve_fraction"]
            if key == "flow":
                metrics["flow_cov"] = energy_totals_one("cov", Xs, Fs)
    dist = MeshDistance(V0, F0)
    d_in = dist.query(Vd)[1]
    metrics["hausdorff_over_diag"] = hausdorff_distance(V0, F0, Vd, Fd) / diag
    metrics["mean_distance_over_diag"] = float(d_in.mean() / diag)
    metrics["min_angle_deg"] = angle_statistics(Vd, Fd)["min"]
    metrics.update(orientation_metrics(V0, F0, Vd, Fd, dist, info["face_references"]))
    return MeshArtifact(V=Vd, F=Fd, vertex_fields={"energy": E_final, "ruling": ruling_directions(Vd, Fd)},
                        arrays={"history": history}, metrics=metrics, info={"final_energy": last, "round_stop": info["stop"]})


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
