"""develop: flow the mesh to a nearby piecewise developable mesh (thesis §7.2–7.3).

A schedule of rounds; each round minimises one discrete developability energy (§7.2, appendix C)
with one optimiser (§7.3.1) until a stopping rule holds, optionally after a 4-1 midpoint
subdivision (§7.3.2: seams are regularised by flowing coarse first, then refining). After every step,
triangles with small angles are repaired (§7.3.1, Figure 7.14: flip caps, collapse needles), which
resets the optimiser's memory. The flow runs on a copy scaled to unit bounding-box diagonal (the
energies are scale-invariant, so step sizes and tolerances mean the same on every mesh) and the
result is scaled back to the input's units.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from pipeline.artifacts import MeshArtifact
from pipeline.config import StageConfig

NAME = "develop"
DESCRIPTION = "gradient flow of a developability energy, with remeshing and 4-1 subdivision"
INPUTS = ("coarsen",)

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
    stop: StopRule = StopRule()


class Config(StageConfig):
    rounds: list[Round] = Field(default_factory=lambda: [Round()], min_length=1)
    auto_subdivide: bool = Field(False, description="after a round converges, subdivide and run it again "
                                 "while the mesh stays under max_faces")
    max_faces: int = Field(8000, gt=0, description="auto_subdivide never goes above this face count")
    min_angle_deg: float = Field(3.0, ge=0, lt=30, description="every corner angle is at least this at the end")
    fidelity: float = Field(0.0, ge=0, description="weight of the pull towards the stage input surface (0: off)")


# --------------------------------------------------------------------------- measurements


def developability_metrics(V: np.ndarray, F: np.ndarray) -> dict:
    """DAF = area-weighted fraction of interior vertices with |K| < 1e-3 rad; vertex fractions below
    1e-3 and 1e-2; max and p99 |K| over interior vertices (K = angle defect)."""
    from pipeline.geometry.mesh import boundary_vertex_mask
    from pipeline.geometry.quantities import angle_defect, vertex_areas

    K = np.abs(angle_defect(V, F))
    interior = ~boundary_vertex_mask(F, len(V))
    interior &= np.bincount(F.ravel(), minlength=len(V)) > 0
    A = vertex_areas(V, F, kind="barycentric")
    k, a = K[interior], A[interior]
    if len(k) == 0:
        return {"daf": 1.0, "vertex_fraction_K_1e-3": 1.0, "vertex_fraction_K_1e-2": 1.0, "max_abs_K": 0.0, "p99_abs_K": 0.0}
    return {"daf": float(a[k < 1e-3].sum() / a.sum()), "vertex_fraction_K_1e-3": float(np.mean(k < 1e-3)),
            "vertex_fraction_K_1e-2": float(np.mean(k < 1e-2)), "max_abs_K": float(k.max()),
            "p99_abs_K": float(np.percentile(k, 99))}


def energy_totals(V: np.ndarray, F: np.ndarray) -> dict:
    """Every developability energy summed over vertices (they can disagree: report all)."""
    from pipeline.geometry.developability import energy, star_topology

    topo = star_topology(F, len(V))
    return {name: float(energy(name, V, F, topo)[0].sum()) for name in ALL_ENERGIES}


# --------------------------------------------------------------------------- the flow


def _objective(name: str, F: np.ndarray, n: int, fidelity: float, target):
    """x (3n,) -> (E, ∇E): the developability energy plus fidelity·Σ_v A_v d(x_v, input)² / ΣA."""
    from pipeline.geometry.developability import energy, star_topology
    from pipeline.geometry.quantities import vertex_areas

    topo = star_topology(F, n)

    def fun(x):
        X = x.reshape(n, 3)
        E, G = energy(name, X, F, topo)
        f = float(E.sum())
        if fidelity > 0:
            A = vertex_areas(X, F, kind="barycentric")
            P, d, _ = target.query(X)
            w = fidelity * A / A.sum()
            f += float(w @ (d ** 2))
            G = G + 2.0 * w[:, None] * (X - P)  # ∇ d² = 2 (x − closest point), area weight held fixed
        return f, G.ravel()

    return fun


def _converged(history: list[float], rule: StopRule, gnorm: float, n: int) -> bool:
    if gnorm / np.sqrt(n) < rule.gradient_tolerance:
        return True
    if len(history) > rule.window:
        old, new = history[-rule.window - 1], history[-1]
        return old <= 0 or (old - new) / old < rule.relative_decrease
    return False


def flow(V: np.ndarray, F: np.ndarray, config: Config, progress=None):
    """Run the schedule on (V, F) (already unit-scaled). Returns (V, F, history rows, steps)."""
    from pipeline.geometry.distance import MeshDistance
    from pipeline.geometry.optimize import make_optimizer
    from pipeline.geometry.flow_remesh import repair_small_angles
    from pipeline.geometry.subdivision import midpoint_subdivide

    target = MeshDistance(V, F) if config.fidelity > 0 else None
    rounds = list(config.rounds)
    history: list[tuple] = []  # (round, iteration, energy, gradient norm / sqrt(n), faces)
    steps = 0
    r = 0
    while r < len(rounds):
        rnd = rounds[r]
        if rnd.subdivide_before:
            V, F = midpoint_subdivide(V, F)
        opts = {"step": rnd.step} if rnd.optimizer == "fixed" else {}
        opt = make_optimizer(rnd.optimizer, **opts)
        fun = _objective(rnd.energy, F, len(V), config.fidelity, target)
        x = V.ravel().copy()
        f, g = fun(x)
        energies = [f]
        converged = False
        for it in range(rnd.max_iterations):
            res = opt(fun, x, f, g)
            steps += 1
            if not res.ok:
                converged = True  # no descent step exists at this resolution
                break
            x, f, g = res.x, res.f, res.g
            V = x.reshape(-1, 3)
            V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
            if changed:
                V, F = V2, F2
                opt.reset()  # the variables changed meaning
                fun = _objective(rnd.energy, F, len(V), config.fidelity, target)
                x = V.ravel().copy()
                f, g = fun(x)
            gnorm = float(np.linalg.norm(g))
            energies.append(f)
            history.append((r, it, f, gnorm / np.sqrt(len(V)), len(F)))
            if progress is not None:
                progress.update()
                progress.set_postfix(round=r, energy=f"{f:.4g}", grad=f"{gnorm / np.sqrt(len(V)):.2e}", faces=len(F))
            if _converged(energies, rnd.stop, gnorm, len(V)):
                converged = True
                break
        V = x.reshape(-1, 3)
        if config.auto_subdivide and converged and 4 * len(F) <= config.max_faces and r == len(rounds) - 1:
            rounds.append(rnd.model_copy(update={"subdivide_before": True}))
        r += 1
    V, F, _ = repair_small_angles(V, F, config.min_angle_deg)
    return V, F, np.asarray(history, dtype=np.float64).reshape(-1, 5), steps


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.developability import energy, ruling_directions, star_topology
    from pipeline.geometry.distance import MeshDistance, hausdorff_distance
    from pipeline.geometry.quantities import angle_statistics

    src = inputs["coarsen"]
    V0, F0 = np.asarray(src.V), np.asarray(src.F)
    lo, hi = V0.min(axis=0), V0.max(axis=0)
    center, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    X = (V0 - center) / diag
    total = sum(r.max_iterations for r in config.rounds) * (4 if config.auto_subdivide else 1)
    with context.progress(total=total, desc="flow", unit="step") as bar:
        Xd, Fd, history, steps = flow(X, F0, config, bar)
    Vd = Xd * diag + center
    last = config.rounds[-1].energy
    topo = star_topology(Fd, len(Vd))
    E_final = energy(last, Xd, Fd, topo)[0]
    metrics = {"faces_in": len(F0), "faces": len(Fd), "steps": steps}
    metrics.update({f"start_{k}": v for k, v in energy_totals(X, F0).items()})
    metrics.update({f"end_{k}": v for k, v in energy_totals(Xd, Fd).items()})
    metrics.update(developability_metrics(Vd, Fd))
    d_in = MeshDistance(V0, F0).query(Vd)[1]
    metrics["hausdorff_over_diag"] = hausdorff_distance(V0, F0, Vd, Fd) / diag
    metrics["mean_distance_over_diag"] = float(d_in.mean() / diag)
    metrics["min_angle_deg"] = angle_statistics(Vd, Fd)["min"]
    return MeshArtifact(V=Vd, F=Fd, vertex_fields={"energy": E_final, "ruling": ruling_directions(Vd, Fd)},
                        arrays={"history": history}, metrics=metrics, info={"final_energy": last})


def preview(artifact: MeshArtifact, path: Path) -> None:
    from pipeline.geometry.quantities import angle_defect
    from pipeline.report import render_mesh

    K = np.abs(angle_defect(artifact.V, artifact.F))
    m = artifact.metrics
    render_mesh(artifact.V, artifact.F, path, face_values=np.log10(K[artifact.F].mean(axis=1) + 1e-6),
                cmap="magma", colorbar_label="log10 |angle defect|",
                title=f"develop: {int(m['faces'])} faces, DAF {m['daf']:.2f}, "
                      f"Hausdorff {100 * m['hausdorff_over_diag']:.2f} % of diag")
