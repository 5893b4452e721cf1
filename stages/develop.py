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


# --------------------------------------------------------------------------- measurements


def developability_metrics(V: np.ndarray, F: np.ndarray) -> dict:
    """DAF = area-weighted fraction of interior vertices with |K| < 1e-3 rad; vertex fractions below
    1e-3 and 1e-2; max and p99 |K| over interior vertices (K = angle defect)."""
    from pipeline.geometry.core.topology import boundary_vertex_mask
    from pipeline.geometry.core.quantities import angle_defect, vertex_areas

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


def seam_metrics(V: np.ndarray, F: np.ndarray, threshold: float = 1e-3) -> dict:
    """How the curvature is arranged: on seam curves or on isolated cones.

    The *curved* vertices are the interior vertices with |K| ≥ ``threshold`` (the complement of the
    DAF set). Each is classified by how many curved vertices it is joined to by an edge: ≥ 2 (it
    lies on a seam curve, or in a band), 1 (a curve end) or 0 (an isolated cone). Returned:

    * ``curved_vertices``: their number;
    * ``seam_curve_fraction``: fraction of curved vertices with ≥ 2 curved neighbours;
    * ``isolated_fraction``: fraction with none;
    * ``seam_curve_K_fraction`` / ``isolated_K_fraction``: the same, weighted by |K| (a few
      strong cones carry much of the curvature while being few vertices);
    * ``curved_components``: connected pieces of the curved set (edges between curved vertices).
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pipeline.geometry.core.topology import boundary_vertex_mask, unique_edges
    from pipeline.geometry.core.quantities import angle_defect

    n = len(V)
    K = np.abs(angle_defect(V, F))
    interior = ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)
    hot = interior & (K >= threshold)
    out = {"curved_vertices": int(hot.sum()), "seam_curve_fraction": 1.0, "isolated_fraction": 0.0,
           "seam_curve_K_fraction": 1.0, "isolated_K_fraction": 0.0, "curved_components": 0}
    if not hot.any():
        return out
    E, _ = unique_edges(F)
    E = E[hot[E[:, 0]] & hot[E[:, 1]]]
    nb = np.bincount(E.ravel(), minlength=n)
    h = np.flatnonzero(hot)
    k, c = K[h], nb[h]
    g = sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    labels = connected_components(g, directed=False)[1]
    out.update(seam_curve_fraction=float(np.mean(c >= 2)), isolated_fraction=float(np.mean(c == 0)),
               seam_curve_K_fraction=float(k[c >= 2].sum() / k.sum()),
               isolated_K_fraction=float(k[c == 0].sum() / k.sum()),
               curved_components=int(len(np.unique(labels[h]))))
    return out


def seam_vertices(V: np.ndarray, F: np.ndarray, name: str, energy_threshold: float, defect_threshold: float = 0.0,
                  min_size: int = 1) -> np.ndarray:
    """Boolean mask of the seam vertices of a flowed mesh: per-vertex energy ``name`` ≥
    ``energy_threshold`` (the vertices the flow could not make hinges: where the Gauss image is
    wide, i.e. where the curvature sits, §7.2.4), or |K| ≥ ``defect_threshold`` (> 0; spikes have a
    large Gauss image of small width, which the covariance energy misses, §7.2.3). Connected groups
    (through mesh edges) of fewer than ``min_size`` seam vertices are dropped."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pipeline.geometry.developable.energies import energy
    from pipeline.geometry.core.topology import unique_edges
    from pipeline.geometry.core.quantities import angle_defect

    n = len(V)
    S = energy(name, V, F)[0] >= energy_threshold
    if defect_threshold > 0:
        S |= np.abs(angle_defect(V, F)) >= defect_threshold
    if min_size > 1 and S.any():
        E, _ = unique_edges(F)
        E = E[S[E[:, 0]] & S[E[:, 1]]]
        labels = connected_components(sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n)),
                                      directed=False)[1]
        size = np.bincount(labels[S], minlength=n)
        S &= size[labels] >= min_size
    return S


def orientation_metrics(V0: np.ndarray, F0: np.ndarray, V: np.ndarray, F: np.ndarray, distance=None,
                        references: np.ndarray | None = None) -> dict:
    """Inverted and folded faces of the result (V, F) against the stage input (V0, F0).

    * ``inverted_faces``: faces whose unit normal turned by more than 90° from the input normal
      they were flowed from (``references``, one per face: the input's vertex normals carried
      through subdivision and remeshing); without references, the nearest-face test below.
    * ``opposed_faces``: faces whose normal points against the normal of the input face closest
      to their centroid (N_f · N_in < 0). Stricter: it also counts faces that are fine but sit
      nearer the *other* side of a part thinner than the flow moved (ear tips), or that passed
      through it.
    * ``folded_edges``: interior edges whose two faces turn by more than 150° (N_f · N_g <
      cos 150°): a fold-over (a sheet doubling back on itself), not a crease a fabricator can bend.
    * ``max_dihedral_turn_deg``: the largest turn between adjacent face normals.
    """
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.core.topology import edge_faces
    from pipeline.geometry.core.quantities import face_normals

    N, N0 = face_normals(V, F), face_normals(V0, F0)
    dist = distance if distance is not None else MeshDistance(V0, F0)
    nearest = dist.query(V[F].mean(axis=1))[2]
    opposed = int(np.count_nonzero(np.einsum("ij,ij->i", N, N0[nearest]) < 0))
    inverted = opposed if references is None else int(np.count_nonzero(np.einsum("ij,ij->i", N, references) < 0))
    ef = edge_faces(F)
    ef = ef[(ef >= 0).all(axis=1)]
    c = np.clip(np.einsum("ij,ij->i", N[ef[:, 0]], N[ef[:, 1]]), -1.0, 1.0)
    return {"inverted_faces": inverted, "opposed_faces": opposed, "folded_edges": int(np.count_nonzero(c < np.cos(np.radians(150.0)))),
            "max_dihedral_turn_deg": float(np.degrees(np.arccos(c.min()))) if len(c) else 0.0}


def energy_totals_one(name: str, V: np.ndarray, F: np.ndarray) -> float:
    """One developability energy summed over vertices."""
    from pipeline.geometry.developable.energies import energy

    return float(energy(name, V, F)[0].sum())


def energy_totals(V: np.ndarray, F: np.ndarray) -> dict:
    """Every developability energy summed over vertices (they can disagree: report all)."""
    from pipeline.geometry.developable.energies import energy, star_topology

    topo = star_topology(F, len(V))
    return {name: float(energy(name, V, F, topo)[0].sum()) for name in ALL_ENERGIES}


# --------------------------------------------------------------------------- the flow


class _FoldGuard:
    """Rejects flow steps that flip a face or fold the surface over (line-search trials only).

    The covariance energies see a face only through the line N_f N_fᵀ, so N_f → −N_f costs
    nothing: left alone the flow turns small faces inside out and folds thin features (ears,
    horns) flat onto themselves. A trial point x is rejected (treated as E = +∞, so the weak-Wolfe
    search bisects back) when a face normal turned by more than ``max_turn_deg`` since the start
    of the step, or an interior edge folds (its faces turn by more than 150°) that did not
    already.
    """

    def __init__(self, F: np.ndarray, max_turn_deg: float):
        from pipeline.geometry.core.topology import edge_faces

        self.F = F
        ef = edge_faces(F)
        self.ef = ef[(ef >= 0).all(axis=1)]
        self.cos_turn = float(np.cos(np.radians(max_turn_deg)))
        self.cos_fold = float(np.cos(np.radians(150.0)))
        self.N = None
        self.folded = None
        self.check_folds = False

    def _normals(self, X):
        from pipeline.geometry.core.quantities import face_normals

        return face_normals(X, self.F)

    def _edge_cos(self, N):
        a, b = N[self.ef[:, 0]], N[self.ef[:, 1]]
        return (a * b).sum(axis=1)

    def set(self, x: np.ndarray) -> None:
        self.N = self._normals(x.reshape(-1, 3))
        self.folded = self._edge_cos(self.N) < self.cos_fold

    def ok(self, x: np.ndarray) -> bool:
        N = self._normals(x.reshape(-1, 3))
        if np.any((N * self.N).sum(axis=1) < self.cos_turn):
            return False
        return not (self.check_folds and np.any((self._edge_cos(N) < self.cos_fold) & ~self.folded))


def _orientation_penalty(X: np.ndarray, F: np.ndarray, R: np.ndarray, cos_limit: float, weight: float):
    """w Σ_f max(0, cos α − N_f·R_f)²: zero while every face normal N_f stays within α of its
    reference direction R_f (the input's normal there), quadratic beyond. Scale-invariant, like
    the developability energies. Returns (E, G (n,3)).

    ∂(N·R)/∂n = (R − (N·R) N)/|n| for n = e1 × e2 (e1 = x_b − x_a, e2 = x_c − x_a), hence with
    u = ∂E/∂n: ∇_b = e2 × u, ∇_c = u × e1, ∇_a = −∇_b − ∇_c.
    """
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    e1, e2 = b - a, c - a
    n = np.cross(e1, e2)
    ln = np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    N = n / ln[:, None]
    s = (N * R).sum(axis=1)
    viol = np.maximum(cos_limit - s, 0.0)
    E = weight * float(viol @ viol)
    G = np.zeros_like(X)
    hit = np.flatnonzero(viol > 0)
    if hit.size:
        k = hit
        u = (-2.0 * weight * viol[k] / ln[k])[:, None] * (R[k] - s[k, None] * N[k])
        gb, gc = np.cross(e2[k], u), np.cross(u, e1[k])
        for col, gv in ((1, gb), (2, gc), (0, -(gb + gc))):
            idx = F[k, col]
            for j in range(3):
                G[:, j] += np.bincount(idx, weights=gv[:, j], minlength=len(X))
    return E, G


def _defect_penalty(X: np.ndarray, F: np.ndarray, interior: np.ndarray, cutoff: float, weight: float,
                    smoothing: float = 0.0):
    """w Σ_v min(K_v², τ²) over interior vertices (K = angle defect (7.1), τ = ``cutoff``).

    With ``smoothing`` δ > 0 the quadratic is replaced by the smoothed absolute value
    φ(K) = √(K² + δ²) − δ (truncated at φ(τ) likewise): L1-like, it keeps pulling |K| ≪ τ to
    exactly 0 where the quadratic's pull fades with K (the flow then stalls at |K| ~ 1e-3..1e-2).

    A truncated quadratic: vertices that are nearly developable (|K| < τ) are pulled to K = 0,
    seam and cone vertices (|K| ≥ τ) feel nothing, so the curvature the surface must keep
    (Gauss–Bonnet) collects on the seams instead of being spread out. Returns (E, G (n,3)).
    Angle gradients (C.3), for a counter-clockwise face (i, j, k) with unit normal N:
    ∇_j θ_i = −N × (x_j − x_i)/|x_j − x_i|², ∇_k θ_i = N × (x_k − x_i)/|x_k − x_i|², ∇_i θ_i = −∇_j θ_i − ∇_k θ_i.
    """
    from pipeline.geometry.core.quantities import corner_angles

    n = len(X)
    theta = corner_angles(X, F)
    K = 2 * np.pi - np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    K = np.where(interior, K, 0.0)
    active = np.abs(K) < cutoff
    if smoothing > 0:
        root = np.sqrt(K * K + smoothing * smoothing)
        cap = np.sqrt(cutoff * cutoff + smoothing * smoothing) - smoothing
        E = weight * float(np.sum(np.where(active, root - smoothing, cap)[interior]))
        dK = np.where(active & interior, weight * K / root, 0.0)
    else:
        E = weight * float(np.sum(np.where(active, K * K, cutoff * cutoff)[interior]))
        dK = np.where(active & interior, 2.0 * weight * K, 0.0)  # ∂E/∂K_v
    dtheta = -dK[F]  # ∂E/∂θ at each corner (K = 2π − Σθ)
    G = np.zeros_like(X)
    if not np.any(dtheta):
        return E, G
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    Nf = np.cross(b - a, c - a)
    Nf /= np.maximum(np.linalg.norm(Nf, axis=1, keepdims=True), 1e-300)
    P = (a, b, c)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        eij, eik = P[j] - P[i], P[k] - P[i]
        gj = -np.cross(Nf, eij) / (eij * eij).sum(axis=1, keepdims=True)
        gk = np.cross(Nf, eik) / (eik * eik).sum(axis=1, keepdims=True)
        w = dtheta[:, i:i + 1]
        for col, gv in ((F[:, i], -(gj + gk) * w), (F[:, j], gj * w), (F[:, k], gk * w)):
            for d in range(3):
                G[:, d] += np.bincount(col, weights=gv[:, d], minlength=n)
    return E, G


def _defect_jacobian(X: np.ndarray, F: np.ndarray):
    """Angle defects K (n,) and their sparse Jacobian J (n, 3n): row v = ∇K_v = −Σ_f ∇θ_v^f (C.3)."""
    import scipy.sparse as sp

    from pipeline.geometry.core.quantities import corner_angles

    n = len(X)
    theta = corner_angles(X, F)
    K = 2 * np.pi - np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    a, b, c = X[F[:, 0]], X[F[:, 1]], X[F[:, 2]]
    Nf = np.cross(b - a, c - a)
    Nf /= np.maximum(np.linalg.norm(Nf, axis=1, keepdims=True), 1e-300)
    P = (a, b, c)
    rows, cols, vals = [], [], []
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        eij, eik = P[j] - P[i], P[k] - P[i]
        gj = -np.cross(Nf, eij) / (eij * eij).sum(axis=1, keepdims=True)
        gk = np.cross(Nf, eik) / (eik * eik).sum(axis=1, keepdims=True)
        for col, gv in ((F[:, i], gj + gk), (F[:, j], -gj), (F[:, k], -gk)):  # ∇K = −∇θ
            for d in range(3):
                rows.append(F[:, i])
                cols.append(3 * col + d)
                vals.append(gv[:, d])
    J = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, 3 * n))
    return K, J


def snap_flat(X: np.ndarray, F: np.ndarray, cutoff: float, iterations: int, min_angle_deg: float,
              max_turn_deg: float = 10.0, max_total_turn_deg: float = 45.0, references: np.ndarray | None = None,
              max_move: float = np.inf, free: np.ndarray | None = None):
    """Project nearly developable vertices onto K = 0 with least motion (Gauss–Newton).

    The vertices with |K| < ``cutoff`` at the start (interior only) are the constraints K_v(x) = 0;
    seam and cone vertices stay free to take up the curvature (Gauss–Bonnet). Each iteration takes
    the minimum-norm linearised correction δ = −Jᵀ (J Jᵀ + μI)⁻¹ K (J = ∂K/∂x of the constrained
    rows), halved until Σ K² over the constrained rows decreases, no corner drops below
    ``min_angle_deg`` and no face normal turns by more than ``max_turn_deg`` in the iteration nor
    by more than ``max_total_turn_deg`` since the snap began, no face inverts against
    ``references``, no edge folds over and no vertex moves further than ``max_move`` in total.
    Constraints that cannot be met without breaking one of these are released (``snap_dropped``).
    ``free`` (optional mask): vertices that are never constraints (the seams), whatever their |K|.
    Returns (X, stats).
    The caller repairs small angles afterwards (with a lower floor here, a snap can proceed past
    triangles that sit exactly at the flow's minimum angle).
    """
    import warnings

    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from pipeline.geometry.core.topology import boundary_vertex_mask
    from pipeline.geometry.core.quantities import corner_angles, face_normals

    n = len(X)
    interior = ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)
    K, J = _defect_jacobian(X, F)
    cand = interior & (np.abs(K) < cutoff)
    if free is not None:
        cand &= ~free
    rows = np.flatnonzero(cand)
    stats = {"snap_constraints": int(len(rows)), "snap_iterations": 0}
    if len(rows) == 0:
        return X, stats
    thr = np.radians(min_angle_deg)
    cos_turn = np.cos(np.radians(max_turn_deg))
    err = float(K[rows] @ K[rows])
    N_start = face_normals(X, F)
    X_start = X.copy()
    cos_total = np.cos(np.radians(max_total_turn_deg))
    guard = _FoldGuard(F, 180.0)
    guard.set(X.ravel())
    guard.check_folds = True  # no new fold-overs (edges turning > 150°)
    upright = None if references is None else (N_start * references).sum(axis=1) >= 0
    stats["snap_dropped"] = 0

    def angle_defect_all(Xt):
        """2π − Σθ at every vertex (boundary ones included, as in :func:`_defect_jacobian`)."""
        return 2 * np.pi - np.bincount(F.ravel(), weights=corner_angles(Xt, F).ravel(), minlength=n)

    def bad_faces(Xt, Nt):
        """Faces the trial would damage: too thin, turned too far, inverted, or on a new fold."""
        bad = corner_angles(Xt, F).min(axis=1) < thr
        bad |= (Nt * N0).sum(axis=1) < cos_turn
        bad |= (Nt * N_start).sum(axis=1) < cos_total
        if upright is not None:
            bad |= upright & ((Nt * references).sum(axis=1) < 0)
        c = guard._edge_cos(Nt)
        new_folds = guard.ef[(c < guard.cos_fold) & ~guard.folded]
        bad[new_folds.ravel()] = True
        if np.isfinite(max_move):
            far = np.linalg.norm(Xt - X_start, axis=1) > max_move
            bad |= far[F].any(axis=1)
        return bad

    for _ in range(iterations):
        Jr = J[rows]
        A = (Jr @ Jr.T).tocsc()
        mu = 1e-10 * float(A.diagonal().mean())
        if err < 1e-18:
            break  # already on K = 0 (e.g. a flat sheet): nothing to snap
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", spla.MatrixRankWarning)
                y = spla.spsolve(A + mu * sp.identity(len(rows), format="csc"), K[rows])
        except Exception:  # singular system (MatrixRankWarning raised as an error): stop snapping
            break
        delta = -(Jr.T @ y).reshape(n, 3)
        N0 = face_normals(X, F)
        t = 1.0
        accepted = False
        for _ in range(12):
            Xt = X + t * delta
            Kt = angle_defect_all(Xt)  # the Jacobian only for the accepted step
            et = float(Kt[rows] @ Kt[rows])
            Nt = face_normals(Xt, F)
            if et < err and not np.any(bad_faces(Xt, Nt)):
                accepted = True
                Kt, Jt = _defect_jacobian(Xt, F)
                break
            t *= 0.5
        if not accepted:
            # a few constraints can only be met by damaging faces (thin tips, near-folds): release
            # the vertices of the faces the half step would damage and try again
            hit = np.zeros(n, dtype=bool)
            for t in (2.0 ** -11, 0.5):  # the faces even a tiny step damages; else the half step's
                Xt = X + t * delta
                hit[F[bad_faces(Xt, face_normals(Xt, F))].ravel()] = True
                if hit.any():
                    break
            hit[F[hit[F].any(axis=1)].ravel()] = True  # and their one-ring: it moves them
            keep = ~hit[rows]
            if keep.all():
                break
            stats["snap_dropped"] += int((~keep).sum())
            rows = rows[keep]
            if not len(rows):
                break  # every constraint released: nothing left to snap
            err = float(K[rows] @ K[rows])
            continue
        X, K, J, err = Xt, Kt, Jt, et
        stats["snap_iterations"] += 1
        if err < 1e-18:
            break
    stats["snap_max_abs_K"] = float(np.abs(K[rows]).max(initial=0.0))
    return X, stats


def _face_references(F: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """Per-face reference direction: the normalised sum of its vertices' reference normals."""
    R = Rv[F].sum(axis=1)
    return R / np.maximum(np.linalg.norm(R, axis=1, keepdims=True), 1e-300)


class _Anchor:
    """Fidelity correspondences, refreshed every few steps: for every flowed vertex the closest
    point ``P`` of the stage input (pulls the result onto the input), and for every input vertex
    the nearest flowed vertex ``reverse`` (pulls the result out to input regions it has left, e.g.
    concavities the flow bridged — the other half of the symmetric Hausdorff distance)."""

    def __init__(self, distance, tolerance: float, V0: np.ndarray, F0: np.ndarray):
        from pipeline.geometry.core.quantities import vertex_areas

        self.distance, self.tolerance, self.P = distance, tolerance, None
        self.V0 = V0
        A0 = vertex_areas(V0, F0, kind="barycentric")
        self.w0 = A0 / A0.sum()
        self.reverse = None

    def refresh(self, X: np.ndarray) -> None:
        from scipy.spatial import cKDTree

        self.P = self.distance.query(X)[0]
        self.reverse = cKDTree(X).query(self.V0)[1]


def _objective(name: str, F: np.ndarray, n: int, fidelity: float, target, guard: _FoldGuard | None = None,
               orientation=None, defect=None, energy_weight: float = 1.0, defect_mask=None):
    """x (3n,) -> (E, ∇E): energy_weight · the developability energy, plus the optional penalties
    (orientation, defect) and fidelity·Σ_v A_v (|x_v − p_v| − δ)₊² / ΣA, where p_v is the closest
    point of the stage input to x_v (``target.P``, refreshed by the caller every few steps: a
    closest-point query costs about three energy evaluations) and δ = ``target.tolerance``, plus the
    same for every input vertex against its nearest flowed vertex (weights: input vertex areas).

    With a ``guard`` (set to the current iterate by the caller), trial points it rejects get
    E = +∞ (and a zero gradient), which the line searches treat as "step too long"."""
    from pipeline.geometry.developable.energies import energy, star_topology
    from pipeline.geometry.core.quantities import vertex_areas

    topo = star_topology(F, n)
    if defect is not None:
        from pipeline.geometry.core.topology import boundary_vertex_mask

        interior = ~boundary_vertex_mask(F, n) & (np.bincount(F.ravel(), minlength=n) > 0)
        if defect_mask is not None:
            interior &= defect_mask

    def fun(x):
        if guard is not None and guard.N is not None and not guard.ok(x):
            return np.inf, np.zeros_like(x)
        X = x.reshape(n, 3)
        if energy_weight > 0:
            E, G = energy(name, X, F, topo)
            f, G = energy_weight * float(E.sum()), energy_weight * G
        else:
            f, G = 0.0, np.zeros_like(X)
        if orientation is not None:
            R, cos_limit, weight = orientation
            Eo, Go = _orientation_penalty(X, F, R, cos_limit, weight)
            f += Eo
            G = G + Go
        if defect is not None:
            Ed, Gd = _defect_penalty(X, F, interior, *defect)
            f += Ed
            G = G + Gd
        if fidelity > 0:
            A = vertex_areas(X, F, kind="barycentric")
            w = fidelity * A / A.sum()
            D = X - target.P
            d = np.linalg.norm(D, axis=1)
            excess = np.maximum(d - target.tolerance, 0.0)
            f += float(w @ (excess ** 2))
            # ∇ (d − δ)₊² = 2 (d − δ)₊ (x − p)/d, with p and the area weights held fixed
            G = G + (2.0 * w * excess / np.maximum(d, 1e-300))[:, None] * D
            # reverse pull: input vertex p_i -> its nearest flowed vertex x_r(i)
            D2 = X[target.reverse] - target.V0
            d2 = np.linalg.norm(D2, axis=1)
            ex2 = np.maximum(d2 - target.tolerance, 0.0)
            w2 = fidelity * target.w0
            f += float(w2 @ (ex2 ** 2))
            g2 = (2.0 * w2 * ex2 / np.maximum(d2, 1e-300))[:, None] * D2
            for j in range(3):
                G[:, j] += np.bincount(target.reverse, weights=g2[:, j], minlength=n)
        return f, G.ravel()

    return fun


def _converged(descents: list[float], f: float, rule: StopRule, gnorm: float, n: int) -> bool:
    """Stop when |g|/√n < tol, or the optimiser's own descent over the last ``window`` steps is below
    ``relative_decrease`` · E. Only the decrease achieved by the steps counts: remeshing changes
    the energy too (up or down) and would otherwise stop the round early or keep it running."""
    if gnorm / np.sqrt(n) < rule.gradient_tolerance:
        return True
    if len(descents) >= rule.window:
        return f <= 0 or sum(descents[-rule.window:]) < rule.relative_decrease * f
    return False


def flow(V: np.ndarray, F: np.ndarray, config: Config, progress=None):
    """Run the schedule on (V, F) (already unit-scaled).

    Returns (V, F, history rows (round, iteration, energy, |g|/√n, faces), info dict with steps,
    evaluations, repairs and per-round stop reasons)."""
    from scipy.spatial import cKDTree

    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.remeshing.small_angles import repair_small_angles
    from pipeline.geometry.developable.optimize import make_optimizer
    from pipeline.geometry.core.quantities import vertex_normals
    from pipeline.geometry.core.subdivision import midpoint_subdivide

    target = _Anchor(MeshDistance(V, F), config.fidelity_tolerance, V, F) if config.fidelity > 0 else None
    # reference normals for the orientation penalty: the input's vertex normals, carried along by
    # subdivision (interpolated) and repair (a vertex inherits its nearest old vertex's)
    Rv = vertex_normals(V, F)
    cos_limit = float(np.cos(np.radians(config.orientation_limit_deg)))

    def objective(rnd, V, F, guard):
        orientation = None
        if config.orientation_weight > 0:
            orientation = (_face_references(F, Rv), cos_limit, config.orientation_weight)
        defect = (rnd.defect_cutoff, rnd.defect_weight, rnd.defect_smoothing) if rnd.defect_weight > 0 else None
        return _objective(rnd.energy, F, len(V), config.fidelity, target, guard, orientation, defect,
                          rnd.energy_weight, None if seam is None else ~seam)

    def seams(name, V, F, threshold, defect):
        return seam_vertices(V, F, name, threshold, defect, config.seam_min_size)

    rounds = list(config.rounds)
    history: list[tuple] = []
    info = {"steps": 0, "evaluations": 0, "repairs": 0, "stop": []}
    r = 0
    seam = None
    while r < len(rounds):
        rnd = rounds[r]
        if rnd.subdivide_before:
            V, F, fields = midpoint_subdivide(V, F, {"R": Rv})
            Rv = fields["R"] / np.maximum(np.linalg.norm(fields["R"], axis=1, keepdims=True), 1e-300)
        seam = None
        if rnd.defect_weight > 0 and rnd.seam_energy > 0:
            seam = seams(rnd.energy, V, F, rnd.seam_energy, rnd.seam_defect)
        if seam is not None:
            info["seam_vertices"] = int(seam.sum())
        opts = {"step": rnd.step} if rnd.optimizer == "fixed" else {}
        opt = make_optimizer(rnd.optimizer, **opts)
        guard = _FoldGuard(F, config.max_face_turn_deg)
        fun = objective(rnd, V, F, guard)
        x = V.ravel().copy()
        guard.set(x)
        if target is not None:
            target.refresh(V)
        f, g = fun(x)
        descents: list[float] = []
        reason = "max_iterations"
        for it in range(rnd.max_iterations):
            res = opt(fun, x, f, g)
            info["steps"] += 1
            info["evaluations"] += res.evaluations
            if not res.ok:
                reason = "no_descent"  # no acceptable step along −g either
                break
            descents.append(f - res.f)
            x, f, g = res.x, res.f, res.g
            V = x.reshape(-1, 3)
            V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
            if changed:
                near = cKDTree(V).query(V2)[1]
                Rv = Rv[near]
                if seam is not None:
                    seam = seam[near]
                V, F = V2, F2
                info["repairs"] += 1
                opt.reset(keep_scale=True)  # the variables were renumbered
                guard = _FoldGuard(F, config.max_face_turn_deg)
                fun = objective(rnd, V, F, guard)
                x = V.ravel().copy()
                guard.set(x)
                if target is not None:
                    target.refresh(V)
                f, g = fun(x)
            else:
                guard.set(x)
                if target is not None and (it + 1) % config.fidelity_refresh == 0:
                    target.refresh(V)  # the objective moved: the next step starts afresh
                    opt.reset(keep_scale=True)
                    f, g = fun(x)
            gnorm = float(np.linalg.norm(g))
            history.append((r, it, f, gnorm / np.sqrt(len(V)), len(F)))
            if progress is not None:
                progress.update()
                progress.set_postfix(round=r, energy=f"{f:.4g}", grad=f"{gnorm / np.sqrt(len(V)):.2e}", faces=len(F))
            if _converged(descents, f, rnd.stop, gnorm, len(V)):
                reason = "converged"
                break
        V = x.reshape(-1, 3)
        info["stop"].append(reason)
        if rnd.defect_weight == 0 and rnd.energy_weight > 0:
            # the paper's flow alone: measured before any polishing round or snap changes it
            info["flow"] = (V.copy(), F.copy())
        if config.auto_subdivide and reason != "max_iterations" and 4 * len(F) <= config.max_faces \
                and r == len(rounds) - 1:
            rounds.append(rnd.model_copy(update={"subdivide_before": True}))
        r += 1
    V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
    if changed:
        Rv = Rv[cKDTree(V).query(V2)[1]]
        V, F = V2, F2
    info["polished"] = (V.copy(), F.copy())
    if config.snap_cutoff > 0 and config.snap_iterations > 0:
        free = None
        if config.snap_seam_energy > 0:
            free = seams(config.rounds[-1].energy, V, F, config.snap_seam_energy, config.snap_seam_defect)
            info["snap_seam_vertices"] = int(free.sum())
        passes = 0
        # the old finish snapped with half the angle floor and repaired in between; with fixed seams
        # the full floor is kept (on bunny the repairs between passes folded 3 edges over, 173°)
        floor = config.min_angle_deg if free is not None else 0.5 * config.min_angle_deg
        for _ in range(3):  # snap, repair (if needed), snap the repaired mesh again
            V, snap_stats = snap_flat(V, F, config.snap_cutoff, config.snap_iterations, floor,
                                      references=_face_references(F, Rv), max_move=config.snap_max_move,
                                      free=free)
            for key in ("snap_iterations", "snap_dropped"):  # totals over the passes
                snap_stats[key] = snap_stats.get(key, 0) + info.get(key, 0)
            info.update(snap_stats)
            passes += 1
            V2, F2, changed = repair_small_angles(V, F, config.min_angle_deg)
            # with fixed seams, a pass that stopped short of K = 0 (iteration cap) gets another go
            unfinished = free is not None and snap_stats.get("snap_max_abs_K", 0.0) > 1e-9 \
                and snap_stats["snap_iterations"] > info.get("_snap_iterations_before", 0)
            info["_snap_iterations_before"] = snap_stats["snap_iterations"]
            if not changed and not unfinished:
                break
            if not changed:
                continue
            near = cKDTree(V).query(V2)[1]
            Rv = Rv[near]
            if free is not None:
                free = free[near]
            V, F = V2, F2
        info["snap_passes"] = passes
        info.pop("_snap_iterations_before", None)
    info["face_references"] = _face_references(F, Rv)
    return V, F, np.asarray(history, dtype=np.float64).reshape(-1, 5), info


def run(inputs: dict, config: Config, context) -> MeshArtifact:
    from pipeline.geometry.developable.energies import energy, ruling_directions, star_topology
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


def figures(artifact: MeshArtifact, folder: Path) -> list[tuple[str, str]]:
    """The run report's pictures of this stage, drawn into ``folder``: the flow's energy and gradient
    norm per iteration over all rounds. Returns ``[(title, file name relative to folder)]``."""
    from pipeline.reports.plots import plot_history

    plot_history(artifact.arrays["history"], folder / "energy.png", title="develop: energy history")
    return [("Develop energy history", "energy.png")]
