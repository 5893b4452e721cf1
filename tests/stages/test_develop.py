"""develop stage: the flow lowers the energy, keeps the minimum angle, subdivides, reports metrics."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.geometry.core.quantities import angle_statistics
from pipeline.geometry.core.topology import genus, is_consistently_oriented, nonmanifold_edges
from stages import develop
from tests.meshdata import perturbed_sphere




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


def test_pre_snap_metrics_are_taken_after_the_hinge_finish(tmp_path):
    """presnap_* measure the mesh the snap receives: without a snap they are the final numbers, and
    the hinge finish changed the mesh since the flow."""
    V, F = perturbed_sphere(seed=2)
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 15}], finish="hinge", hinge_iterations=8,
                    snap_cutoff=0.0, snap_seam_energy=0.01, snap_seam_defect=0.03, seam_min_size=3,
                    min_angle_deg=3.0)
    m = art.metrics
    assert m["hinge_steps"] > 0
    assert m["presnap_daf"] == pytest.approx(m["daf"], abs=1e-12)
    assert m["presnap_hinge_daf"] == pytest.approx(m["hinge_daf"], abs=1e-12)
    assert m["hinge_merit_end"] < m["hinge_merit_start"]


@pytest.mark.parametrize("schedule", [
    {"rounds": [{"max_iterations": 5}]},
    {"rounds": [{"method": "thinning", "max_iterations": 3}], "snap_cutoff": 0.003},
    {"rounds": [{"max_iterations": 5}], "finish": "hinge", "hinge_iterations": 2, "snap_cutoff": 0.003,
     "snap_seam_energy": 0.01, "snap_seam_defect": 0.03},
])
def test_every_schedule_kind_meets_the_stage_contract(tmp_path, schedule):
    """The declared metrics are measured whatever the schedule: the paper's flow, Gauss image
    thinning alone (no pure-flow round: no flow_* metrics) or the hinge finish."""
    V, F = perturbed_sphere(seed=3)
    art = run_stage(V, F, tmp_path, min_angle_deg=3.0, **schedule)
    develop.ARTIFACT.check(art, "develop output")


def test_developable_input_stops_at_once(tmp_path):
    cyl = trimesh.creation.cylinder(radius=1.0, height=3.0, sections=24)
    side = np.abs(cyl.face_normals[:, 2]) < 1e-6
    m = trimesh.Trimesh(cyl.vertices, cyl.faces[side], process=True).subdivide()
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 50}], min_angle_deg=1.0, orientation_weight=10)
    assert art.metrics["steps"] <= 2 and art.info["round_stop"][0] in ("converged", "no_descent")
    assert art.metrics["hausdorff_over_diag"] < 1e-9


def test_a_flow_that_cannot_start_on_a_poor_coarse_mesh_says_so(tmp_path):
    """Rounds without one accepted step (no descent) on a coarse mesh with needles get a note naming the
    rounds and the needles (the Stanford dragon at 1,500 faces: 169 faces below 3°, the flow took no step
    and the run said nothing); a developable input that stops at once, or a round that moved, gets none."""
    V, F = perturbed_sphere()
    history = np.array([[1, 0, 1.0, 1.0, len(F)]])           # round 2 took a step, round 1 none
    assert develop.rounds_without_a_step(history, 2) == [0]
    assert develop.rounds_without_a_step(np.zeros((0, 5)), 2) == [0, 1]
    assert develop.stuck_flow_note([0], ["no_descent", "converged"], 2, V, F, 3.0) is None   # no needles
    Vn = V.copy()   # face 0 made a needle: its third corner almost on its first edge
    Vn[F[0, 2]] = 0.5 * (V[F[0, 0]] + V[F[0, 1]]) + 1e-9 * (V[F[0, 2]] - V[F[0, 0]])
    Fn = F
    note = develop.stuck_flow_note([0, 1], ["no_descent", "no_descent"], 2, Vn, Fn, 3.0)
    assert note.startswith("rounds 1 and 2 of 2 found no step") and "coarsen.target_faces" in note
    assert develop.stuck_flow_note([0], ["converged", "no_descent"], 2, Vn, Fn, 3.0) is None
    assert develop.stuck_flow_note([], ["no_descent"], 1, Vn, Fn, 3.0) is None


@pytest.mark.parametrize("config", ["approximate.yaml", "design.yaml"])
def test_shipped_configs_validate(config):
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "validate", str(root / "configs" / config)],
                         cwd=root, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "valid" in out.stdout


def test_config_carries_exactly_the_settings_the_flow_reads():
    """The flow reads the stage's config by attribute; its protocols list what it reads."""
    from pipeline.geometry.developable.flow import FlowSettings, RoundSettings, StopSettings

    for protocol, model in ((FlowSettings, develop.Config), (RoundSettings, develop.Round),
                            (StopSettings, develop.StopRule)):
        assert set(protocol.__annotations__) == set(model.model_fields), protocol.__name__


def test_a_finish_that_crumples_an_undeveloped_surface_is_undone(tmp_path):
    """A 4-1 subdivided icosphere that the flow leaves as it is (0 steps) holds its curvature at
    isolated vertices (162 of about 0.08 rad each), too small to be seams (seam_min_size 5, and
    less curvature than 5 vertices at the 0.03 defect threshold): the hinge finish can only crumple
    the flat stars around them. It is undone, the mesh is the finish's input and the stage says so."""
    from pipeline.geometry.core.subdivision import midpoint_subdivide

    ico = trimesh.creation.icosphere(subdivisions=2)
    V, F, _ = midpoint_subdivide(np.asarray(ico.vertices), np.asarray(ico.faces), {})
    context = StageContext(workdir=tmp_path, quiet=True)
    config = develop.Config(rounds=[{"max_iterations": 0}], finish="hinge", hinge_iterations=30, snap_cutoff=0.0,
                            seam_min_size=5, snap_seam_energy=0.007, snap_seam_defect=0.03, min_angle_deg=3.0)
    art = develop.run({"coarsen": MeshArtifact(V=V, F=F)}, config, context)
    m = art.metrics
    assert m["hinge_steps"] == 30 and m["hinge_undone"] == 1
    assert m["hinge_daf"] == pytest.approx(m["flow_hinge_daf"], abs=1e-12)
    assert np.array_equal(art.F, F) and np.allclose(art.V, V, atol=1e-12)
    assert any("hinge finish was undone" in n and "hinge-DAF" in n for n in context.notes), context.notes


def test_finish_made_worse_names_fewer_hinges_and_inverted_faces():
    from pipeline.geometry.core.quantities import vertex_normals
    from pipeline.geometry.developable.flow import finish_made_worse

    cyl = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=32)
    Vc, Fc = trimesh.remesh.subdivide(cyl.vertices, cyl.faces)
    V, F = np.asarray(Vc, dtype=float), np.asarray(Fc)
    R = vertex_normals(V, F)
    assert finish_made_worse(V, F, R, V.copy(), F.copy(), R.copy()) is None
    rng = np.random.default_rng(0)
    crumpled = V + 0.02 * rng.standard_normal(V.shape)
    assert "hinge-DAF" in finish_made_worse(V, F, R, crumpled, F, R)
    flipped = F.copy()
    flipped[0] = flipped[0, ::-1]
    assert "inverted faces 0 -> 1" == finish_made_worse(V, F, R, V, flipped, R)


def test_a_finish_may_move_an_inverted_fold_but_not_invert_faces_elsewhere():
    """The finish's input has one face turned inside out (a fold the flow could not open). A finish
    that turns a neighbour of it over as well is not undone for that (the same fold: within
    INVERTED_NEAR mean edge lengths); one that turns a face on the far side of the cylinder is."""
    from pipeline.geometry.core.quantities import vertex_normals
    from pipeline.geometry.developable.flow import finish_made_worse

    cyl = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=32)
    Vc, Fc = trimesh.remesh.subdivide(cyl.vertices, cyl.faces)
    V, F = np.asarray(Vc, dtype=float), np.asarray(Fc)
    R = vertex_normals(V, F)
    C = V[F].mean(axis=1)
    before = F.copy()
    before[0] = before[0, ::-1]
    neighbour = int(np.flatnonzero((np.isin(F, F[0]).sum(axis=1) == 2))[0])
    far = int(np.argmax(np.linalg.norm(C - C[0], axis=1)))
    for other, expected in ((neighbour, None), (far, "inverted faces 1 -> 2")):
        after = before.copy()
        after[other] = after[other, ::-1]
        assert finish_made_worse(V, before, R, V, after, R) == expected


def test_released_cones_and_flat_seams_raise_hinge_daf_and_daf_on_a_real_scan(tmp_path):
    """On the bunny (coarsened to 600 faces, flowed and subdivided once), with the fidelity band of
    the shipped configs: the same 200 finish steps reach a higher hinge-DAF when the stuck peaks are
    released as cones half way, and a higher DAF again when the seams' nearly flat vertices are
    pulled flat; the Hausdorff distance stays at the band."""
    from stages import coarsen
    from tests.meshdata import MESHES, read_obj_geometry

    V, F = read_obj_geometry(MESHES / "bunny.obj")
    context = StageContext(workdir=tmp_path, quiet=True)
    coarse = coarsen.run({"input": MeshArtifact(V=V, F=F)}, coarsen.Config(target_faces=600), context)
    base = dict(rounds=[{"max_iterations": 200}, {"max_iterations": 100, "subdivide_before": True}],
                min_angle_deg=3.0, orientation_weight=10, orientation_limit_deg=60, fidelity=1e7,
                fidelity_tolerance=0.009, seam_min_size=5, finish="hinge", hinge_cg_iterations=30,
                snap_seam_energy=0.007, snap_seam_defect=0.03)

    def develop_with(**finish):
        return develop.run({"coarsen": coarse}, develop.Config(**base, **finish), context).metrics

    plain = develop_with(hinge_iterations=200)
    released = develop_with(hinge_iterations=100, hinge_release_iterations=100)
    flat = develop_with(hinge_iterations=100, hinge_release_iterations=100, hinge_flat_seam_cutoff=0.003)
    assert plain["hinge_released"] == 0 and released["hinge_released"] > 10
    assert released["hinge_daf"] > plain["hinge_daf"] + 0.02
    assert flat["daf"] > released["daf"] + 0.04 and flat["hinge_daf"] > released["hinge_daf"] - 0.01
    for m in (plain, released, flat):
        assert m["hausdorff_over_diag"] < 0.01 and m["inverted_faces"] == 0 and m["min_angle_deg"] >= 3.0 - 1e-9


def test_the_flow_leaves_an_already_developable_region_in_place(tmp_path):
    """A box is developable but for its eight corners. The plain free band lets the flow spread the
    corners' curvature across the faces (vertices far from every corner move 1-2 % of the box off
    its planes); with fidelity_keep_developable the faces keep no free band, so those vertices stay
    on their planes while the corners still flow."""
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.6))
    V, F = box.vertices, box.faces
    for _ in range(3):
        V, F = trimesh.remesh.subdivide(V, F)
    half = np.array([1.0, 0.5, 0.3])

    def off_box(X):
        q = np.abs(X) - half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.abs(np.minimum(q.max(axis=1), 0))

    moved = {}
    for keep in (True, False):
        art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 100}], fidelity=1e7, fidelity_tolerance=0.009,
                        min_angle_deg=3.0, fidelity_keep_developable=keep, finish="none")
        far = np.min(np.linalg.norm(np.abs(art.V)[:, None] - half, axis=2), axis=1) > 0.4
        assert far.sum() > 150
        moved[keep] = off_box(art.V)[far].max()
        assert art.metrics["inverted_faces"] == 0
        # the faces but a corner's neighbourhood are kept: more than four fifths of the area
        assert (art.metrics["kept_developable_share"] > 0.8) == keep
    assert moved[True] < 5e-4 < 5e-3 < moved[False], moved


def test_the_flow_stays_within_its_triangulations_sagitta_on_a_cylinder(tmp_path):
    """An irregularly triangulated cylinder is a developable surface whose stars are not hinges: with
    fidelity_keep_developable the band there is its own sagitta, and almost every vertex ends within
    twice its band of the input; with the plain band a fifth of them drift farther."""
    from scipy.spatial import cKDTree

    import tests.ruled_meshes as rm
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.developable.fidelity import input_tolerances

    V, F = rm.random_cylinder(60, 24)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    band = input_tolerances(V / diag, F, 0.009, True)
    assert np.median(band) < 0.1 * 0.009
    beyond = {}
    for keep in (True, False):
        art = run_stage(V, F, tmp_path, rounds=[{"max_iterations": 60}], fidelity=1e7, fidelity_tolerance=0.009,
                        min_angle_deg=3.0, fidelity_keep_developable=keep, finish="hinge", hinge_iterations=60)
        d = MeshDistance(V, F).query(art.V)[1] / diag
        beyond[keep] = float((d > 2 * band[cKDTree(V).query(art.V)[1]]).mean())
        assert (art.metrics["kept_developable_share"] > 0.9) == keep
    assert beyond[True] < 0.05 < 0.15 < beyond[False], beyond
