"""develop stage: the flow lowers the energy, keeps the minimum angle, subdivides, reports metrics."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.geometry.core.topology import genus, is_consistently_oriented, nonmanifold_edges
from pipeline.geometry.core.topology import boundary_vertex_mask
from pipeline.geometry.core.quantities import angle_defect, angle_statistics
from pipeline.geometry.developable.flow import converged
from pipeline.geometry.developable.metrics import developability_metrics, seam_metrics
from pipeline.geometry.developable.defect import defect_jacobian
from pipeline.geometry.developable.penalties import defect_penalty, orientation_penalty
from pipeline.geometry.developable.seams import finish_seam_mask
from pipeline.geometry.developable.snap import snap_flat
from stages import develop


def perturbed_sphere(seed=0, subdivisions=2):
    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(seed)
    V = np.asarray(ico.vertices) * (1 + 0.15 * rng.standard_normal((len(ico.vertices), 1)))
    return V, np.asarray(ico.faces, dtype=np.int64)


def run_stage(V, F, tmp_path, **cfg):
    config = develop.Config(**cfg)
    return develop.run({"coarsen": MeshArtifact(V=V, F=F)}, config, StageContext(workdir=tmp_path, quiet=True))


@pytest.mark.parametrize("energy, optimizer", [("cov", "lbfgs"), ("comb", "backtracking"), ("cov_enhanced", "fixed")])
def test_flow_lowers_energy_and_keeps_quality(tmp_path, energy, optimizer):
    V, F = perturbed_sphere()
    art = run_stage(V, F, tmp_path, rounds=[{"energy": energy, "optimizer": optimizer, "max_iterations": 40}],
                    min_angle_deg=5.0)
    m = art.metrics
    assert m[f"end_{energy}"] < 0.8 * m[f"start_{energy}"], (m[f"start_{energy}"], m[f"end_{energy}"])
    assert m["min_angle_deg"] >= 5.0 - 1e-9
    assert angle_statistics(art.V, art.F)["min"] >= 5.0 - 1e-9
    assert len(nonmanifold_edges(art.F)) == 0 and is_consistently_oriented(art.F)
    assert genus(art.F, len(art.V)).tolist() == [0]
    assert art.arrays["history"].shape[1] == 5 and len(art.arrays["history"]) >= 1
    assert art.vertex_fields["energy"].shape == (len(art.V),)
    R = art.vertex_fields["ruling"]
    assert np.allclose(np.linalg.norm(R, axis=1), 1.0)
    for key in ("daf", "hausdorff_over_diag", "mean_distance_over_diag", "p99_abs_K", "max_abs_K", "steps"):
        assert np.isfinite(m[key])


def test_subdivision_rounds_and_units(tmp_path):
    V, F = perturbed_sphere(seed=1, subdivisions=1)
    V = V * 250.0 + [10, 20, 30]  # the flow is run unit-scaled and scaled back
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 10}, {"max_iterations": 10, "subdivide_before": True}],
                    min_angle_deg=2.0)
    assert art.metrics["faces"] <= 4 * len(F) and art.metrics["faces"] > 2 * len(F)
    assert art.metrics["hausdorff_over_diag"] < 0.2
    diag = lambda X: np.linalg.norm(X.max(axis=0) - X.min(axis=0))
    assert 0.8 < diag(art.V) / diag(V) < 1.2
    assert np.linalg.norm(art.V.mean(axis=0) - V.mean(axis=0)) < 0.05 * diag(V)


def test_flow_is_deterministic(tmp_path):
    V, F = perturbed_sphere(seed=2)
    a = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 15}])
    b = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 15}])
    assert np.array_equal(a.V, b.V) and np.array_equal(a.F, b.F)


def test_developable_input_stays_put(tmp_path):
    """A cylinder (developable: all interior vertices hinges/flat) has ~zero energy and barely moves."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    # open the caps: keep only the side faces (normals perpendicular to the axis)
    n = cyl.face_normals
    side = np.abs(n[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True)
    m = m.subdivide().subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    art = run_stage(V, F, tmp_path, rounds=[{"energy": "cov", "max_iterations": 20}], min_angle_deg=1.0)
    assert art.metrics["start_cov"] < 1e-10
    assert art.metrics["hausdorff_over_diag"] < 1e-6
    assert art.metrics["daf"] == pytest.approx(1.0)


# --------------------------------------------------------------------------- penalties, snap, stop rule


def finite_difference(fun, X, h=1e-6):
    G = np.zeros_like(X)
    for i in range(len(X)):
        for j in range(3):
            Xp, Xm = X.copy(), X.copy()
            Xp[i, j] += h
            Xm[i, j] -= h
            G[i, j] = (fun(Xp) - fun(Xm)) / (2 * h)
    return G


def test_penalty_gradients_match_finite_differences():
    V, F = perturbed_sphere(seed=3, subdivisions=1)
    rng = np.random.default_rng(3)
    R = rng.standard_normal((len(F), 3))
    R /= np.linalg.norm(R, axis=1, keepdims=True)
    E, G = orientation_penalty(V, F, R, 0.3, 2.0)
    assert E > 0
    Gn = finite_difference(lambda X: orientation_penalty(X, F, R, 0.3, 2.0)[0], V)
    assert np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    interior = np.ones(len(V), dtype=bool)
    E, G = defect_penalty(V, F, interior, 0.3, 5.0)
    Gn = finite_difference(lambda X: defect_penalty(X, F, interior, 0.3, 5.0)[0], V)
    assert np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    # the smoothed-|K| (L1-like) variant, on a subset of the vertices (the seams exempt)
    mask = rng.random(len(V)) < 0.7
    E, G = defect_penalty(V, F, mask, 0.3, 5.0, 1e-2)
    Gn = finite_difference(lambda X: defect_penalty(X, F, mask, 0.3, 5.0, 1e-2)[0], V)
    assert E > 0 and np.abs(G - Gn).max() <= 1e-6 * np.abs(Gn).max()
    assert not G[~mask & ~np.isin(np.arange(len(V)), F[mask[F].any(axis=1)])].any()  # exempt stars feel nothing
    K, J = defect_jacobian(V, F)
    d = 1e-7 * rng.standard_normal(V.shape)
    K2, _ = defect_jacobian(V + d, F)
    assert np.abs(K2 - K - J @ d.ravel()).max() < 1e-10


def test_snap_flattens_nearly_flat_vertices_with_little_motion():
    """A gently bumped cylinder: every interior |K| < 1e-2 goes to ~0; vertices move ≪ the bump."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(0)
    V = V + 1e-2 * rng.standard_normal(V.shape)  # out-of-plane noise: |K| ~ 1e-3..1e-2
    before = developability_metrics(V, F)
    X, stats = snap_flat(V, F, cutoff=1e-2, iterations=20, min_angle_deg=1.0)
    after = developability_metrics(X, F)
    assert stats["snap_constraints"] > 0 and stats["snap_max_abs_K"] < 1e-8
    # every vertex below the cutoff is now flat (DAF -> the fraction below 1e-2), motion ~ the noise
    assert before["daf"] < 0.4
    assert after["daf"] >= before["vertex_fraction_K_1e-2"] - 0.02
    assert np.linalg.norm(X - V, axis=1).max() < 0.05


def test_snap_leaves_free_seam_vertices_alone():
    """With ``free`` (the seams) those vertices are never constraints: every other vertex goes to
    K = 0 and the free ones take up the curvature."""
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide().subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    rng = np.random.default_rng(1)
    V = V + 1e-2 * rng.standard_normal(V.shape)
    interior = ~boundary_vertex_mask(F, len(V))
    free = interior & (np.abs(V[:, 2]) < 0.3)  # the middle ring: seam vertices (rings at z = 0, ±0.75)
    assert 0 < free.sum() < (interior & ~free).sum()
    X, stats = snap_flat(V, F, cutoff=1.0, iterations=30, min_angle_deg=1.0, free=free)
    K = np.abs(angle_defect(X, F))
    assert stats["snap_constraints"] == int((interior & ~free).sum())
    # all constraints met but the few released because meeting them would damage a face
    assert stats["snap_max_abs_K"] < 1e-8
    assert np.sum(K[interior & ~free] > 1e-8) <= stats["snap_dropped"] < 0.05 * stats["snap_constraints"]
    assert np.abs(angle_defect(V, F))[free].sum() > 1e-3 and K[free].max() > 1e-4


def _pyramid(k=9, h=0.5):
    """Square pyramid z = h (1 − max(|x|, |y|)) on a k×k grid with its diagonals as creases: the
    apex is the only vertex with K ≠ 0 (a cone); the crease vertices are straight hinges."""
    x, y = np.meshgrid(np.linspace(-1, 1, k), np.linspace(-1, 1, k))
    V = np.stack([x.ravel(), y.ravel(), (h * (1 - np.maximum(np.abs(x), np.abs(y)))).ravel()], axis=1)
    idx = np.arange(k * k).reshape(k, k)
    F = []
    for i in range(k - 1):
        for j in range(k - 1):
            a, b, c, d = idx[i, j], idx[i, j + 1], idx[i + 1, j + 1], idx[i + 1, j]
            # split each quad along the diagonal pointing at the apex, so the creases are mesh edges
            if (i < k // 2) == (j < k // 2):
                F += [(a, b, c), (a, c, d)]
            else:
                F += [(a, b, d), (b, c, d)]
    return V, np.asarray(F, dtype=np.int64)


def test_seam_metrics_cone_versus_curve():
    V, F = _pyramid()
    m = seam_metrics(V, F)
    assert m["curved_vertices"] == 1 and m["isolated_fraction"] == 1.0 and m["seam_curve_fraction"] == 0.0
    assert m["curved_components"] == 1 and m["isolated_K_fraction"] == 1.0
    # against the definition, on a noisy sphere: count curved neighbours by brute force
    Vs, Fs = perturbed_sphere(seed=5, subdivisions=2)
    K = np.abs(angle_defect(Vs, Fs))
    hot = K >= 0.05
    m = seam_metrics(Vs, Fs, threshold=0.05)
    nbrs = [set() for _ in range(len(Vs))]
    for a, b, c in Fs:
        for u, v in ((a, b), (b, c), (c, a)):
            nbrs[u].add(v)
            nbrs[v].add(u)
    count = np.array([sum(hot[j] for j in nbrs[i]) for i in range(len(Vs))])
    assert m["curved_vertices"] == hot.sum()
    assert m["seam_curve_fraction"] == pytest.approx(np.mean(count[hot] >= 2))
    assert m["isolated_fraction"] == pytest.approx(np.mean(count[hot] == 0))
    assert m["seam_curve_K_fraction"] == pytest.approx(K[hot & (count >= 2)].sum() / K[hot].sum())


def test_seam_vertices_threshold_and_min_size():
    V, F = perturbed_sphere(seed=6)
    from pipeline.geometry.developable.energies import energy

    lam = energy("cov", V, F)[0]
    t = float(np.percentile(lam, 80))
    S1 = finish_seam_mask(V, F, "cov", t)
    assert np.array_equal(S1, lam >= t)
    S2 = finish_seam_mask(V, F, "cov", t, defect_threshold=0.2)
    assert np.array_equal(S2, S1 | (np.abs(angle_defect(V, F)) >= 0.2))
    S3 = finish_seam_mask(V, F, "cov", t, min_size=4)
    assert (S3 <= S1).all() and S3.sum() < S1.sum()
    # every kept vertex lies in a group of >= 4 seam vertices (edge-connected)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from pipeline.geometry.core.topology import unique_edges

    E, _ = unique_edges(F)
    E = E[S3[E[:, 0]] & S3[E[:, 1]]]
    lab = connected_components(sp.coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(len(V),) * 2))[1]
    assert np.bincount(lab[S3]).max() >= 4 and np.bincount(lab[S3])[np.unique(lab[S3])].min() >= 4


def test_stop_rule_ignores_remeshing_jumps():
    rule = develop.StopRule(window=3, relative_decrease=1e-2)
    # the optimiser keeps winning 5 % per step: not converged, whatever remeshing did to E
    assert not converged([0.05, 0.05, 0.05], 1.0, rule, gnorm=1.0, n=1)
    assert converged([1e-4, 1e-4, 1e-4], 1.0, rule, gnorm=1.0, n=1)
    assert converged([1.0], 1.0, develop.StopRule(gradient_tolerance=1e-3), gnorm=1e-6, n=4)


def test_full_schedule_metrics_and_orientation(tmp_path):
    """Polish + snap raise DAF, no face turns over, min angle and topology hold, metrics present."""
    V, F = perturbed_sphere(seed=4)
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 15},
                                            {"max_iterations": 10, "subdivide_before": True},
                                            {"max_iterations": 10, "defect_weight": 1000, "defect_cutoff": 0.03}],
                    orientation_weight=10, fidelity=1e4, fidelity_tolerance=0.01, snap_cutoff=0.01, min_angle_deg=3.0)
    m = art.metrics
    for key in ("inverted_faces", "opposed_faces", "folded_edges", "max_dihedral_turn_deg", "evaluations",
                "repairs", "snap_constraints", "snap_max_abs_K", "faces_in", "faces"):
        assert np.isfinite(m[key]), key
    for name in develop.ALL_ENERGIES:
        assert np.isfinite(m[f"start_{name}"]) and np.isfinite(m[f"end_{name}"])
    assert m["inverted_faces"] == 0 and m["folded_edges"] == 0
    assert m["min_angle_deg"] >= 3.0 - 1e-9
    assert m["daf"] > 0.5 and m["end_cov"] < m["start_cov"]
    assert len(nonmanifold_edges(art.F)) == 0 and is_consistently_oriented(art.F)
    assert len(art.info["round_stop"]) == 3


def test_seam_aware_schedule_reports_each_step(tmp_path):
    """The shipped schedule's shape on a small mesh: flow, seam-exempt polish, seam-free snap. The
    manifest carries the pure-flow and pre-snap DAF beside the final one, and the seam metrics."""
    V, F = perturbed_sphere(seed=4)
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 15},
                                            {"max_iterations": 10, "subdivide_before": True},
                                            {"max_iterations": 10, "defect_weight": 10, "defect_cutoff": 1.0,
                                             "defect_smoothing": 1e-4, "seam_energy": 0.01, "seam_defect": 0.03}],
                    orientation_weight=10, fidelity=1e4, fidelity_tolerance=0.01, snap_cutoff=1.0,
                    snap_seam_energy=0.01, snap_seam_defect=0.03, seam_min_size=3, snap_max_move=0.01,
                    min_angle_deg=3.0)
    m = art.metrics
    for key in ("flow_daf", "presnap_daf", "flow_cov", "seam_vertices", "snap_seam_vertices", "seam_curve_fraction",
                "isolated_fraction", "seam_curve_K_fraction", "isolated_K_fraction", "curved_components",
                "curved_vertices", "flat_hinge_fraction", "flow_seam_curve_fraction"):
        assert np.isfinite(m[key]), key
    assert 0 <= m["flow_daf"] <= 1 and 0 <= m["presnap_daf"] <= 1
    assert m["snap_seam_vertices"] > 0 and m["snap_constraints"] > 0
    assert m["daf"] >= m["presnap_daf"] - 0.05
    assert m["inverted_faces"] == 0 and m["min_angle_deg"] >= 3.0 - 1e-9
    assert len(nonmanifold_edges(art.F)) == 0 and is_consistently_oriented(art.F)


def test_developable_input_stops_at_once(tmp_path):
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 50}], min_angle_deg=1.0, orientation_weight=10)
    assert art.metrics["steps"] <= 2 and art.info["round_stop"][0] in ("converged", "no_descent")
    assert art.metrics["hausdorff_over_diag"] < 1e-9


@pytest.mark.parametrize("config", ["approximate.yaml", "design.yaml"])
def test_shipped_configs_validate(config):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "validate", str(root / "configs" / config)],
                         cwd=root, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "valid" in out.stdout
