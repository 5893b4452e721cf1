"""coarsen stage: target, quality metrics, cleaning-only below target, and the optional pre-smoothing."""

import numpy as np
import pytest
import trimesh

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.io import read_mesh
from stages import coarsen

from tests.meshdata import MESHES


def run_stage(V, F, tmp_path, **cfg):
    return coarsen.run({"input": MeshArtifact(V=V, F=F)}, coarsen.Config(**cfg),
                       StageContext(workdir=tmp_path, quiet=True))


def test_spot_to_target_with_metrics(tmp_path):
    V, F, _ = read_mesh(MESHES / "spot.obj")
    art = run_stage(V, F, tmp_path, target_faces=1200)
    m = art.metrics
    assert abs(m["faces"] - 1200) <= 120 and m["faces"] == len(art.F)
    assert m["min_angle_deg"] >= 20 and m["share_30_90"] >= 0.95
    assert m["hausdorff_over_diag"] <= 0.015
    assert m["boundary_loops"] == m["boundary_loops_in"] == 0
    coarsen.preview(art, tmp_path / "p.png")
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"


def test_below_target_is_refined_on_its_own_surface(tmp_path):
    """The 50-face hemisphere with a 3000-face target is remeshed up to it: the face count on target,
    well-shaped triangles, still closed, every vertex on the input's own faces; with
    refine_below_target off it is only cleaned (never more faces)."""
    from pipeline.geometry.core.distance import MeshDistance

    V, F, _ = read_mesh(MESHES / "hemisphere.obj")
    art = run_stage(V, F, tmp_path, target_faces=3000)
    m = art.metrics
    assert abs(m["faces"] - 3000) <= 150 and m["min_angle_deg"] >= 20
    assert m["boundary_loops"] == m["boundary_loops_in"] == 0
    assert MeshDistance(V, F).query(np.asarray(art.V))[1].max() < 1e-9 * np.linalg.norm(np.ptp(V, axis=0))
    kept = run_stage(V, F, tmp_path, target_faces=3000, refine_below_target=False)
    assert len(kept.F) <= len(F)
    assert kept.metrics["hausdorff_over_diag"] < 0.05


def noisy_sphere(seed=0, sigma=0.01):
    ico = trimesh.creation.icosphere(subdivisions=4)
    V = np.asarray(ico.vertices)
    rng = np.random.default_rng(seed)
    return V * (1 + sigma * rng.standard_normal((len(V), 1))), np.asarray(ico.faces, dtype=np.int64)


@pytest.mark.parametrize("energy", ["curved_hessian", "laplacian"])
def test_presmooth_removes_scanner_noise(tmp_path, energy):
    V, F = noisy_sphere()
    plain = run_stage(V, F, tmp_path, target_faces=4000, remesh_iterations=0)
    smooth = run_stage(V, F, tmp_path, target_faces=4000, remesh_iterations=0,
                       presmooth={"energy": energy, "alpha": 1.0, "iterations": 1})
    radial_error = lambda X: np.abs(np.linalg.norm(X, axis=1) - np.linalg.norm(X, axis=1).mean()).mean()
    assert radial_error(smooth.V) < 0.5 * radial_error(plain.V)


def noisy_annulus(rings=16, sectors=96, r0=0.3, r1=1.0, sigma=0.01, seed=0):
    """A flat annulus (hole in the middle) with Gaussian noise of std sigma in z."""
    r = np.linspace(r0, r1, rings + 1)
    t = np.arange(sectors) * 2 * np.pi / sectors
    R, T = np.meshgrid(r, t, indexing="ij")
    T = T + (np.arange(rings + 1)[:, None] % 2) * np.pi / sectors  # staggered rings: near-equilateral
    V = np.c_[(R * np.cos(T)).ravel(), (R * np.sin(T)).ravel(), np.zeros(R.size)]
    idx = np.arange(R.size).reshape(rings + 1, sectors)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    F = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    V[:, 2] = sigma * np.random.default_rng(seed).standard_normal(len(V))
    return V, F.astype(np.int64)


def test_presmooth_curved_hessian_keeps_boundaries_in_place(tmp_path):
    """Natural boundary conditions (thesis ch. 3): on a noisy flat annulus the curved Hessian smooths
    the noise away and leaves hole and rim where they are; zero-Neumann Laplacian drags them inwards."""
    from pipeline.geometry.core.topology import boundary_vertex_mask

    V, F = noisy_annulus(sigma=1e-3)
    rim = boundary_vertex_mask(F, len(V))
    cfg = dict(target_faces=10_000, remesh_iterations=0)  # below target: presmooth + clean only
    hess = run_stage(V, F, tmp_path, presmooth={"energy": "curved_hessian", "alpha": 1e-2}, **cfg)
    lap = run_stage(V, F, tmp_path, presmooth={"energy": "laplacian", "alpha": 1e-2}, **cfg)
    assert len(hess.V) == len(V) and len(lap.V) == len(V)  # nothing to clean: vertices correspond
    shift = lambda X: np.abs(X[rim, :2] - V[rim, :2]).max()
    assert shift(hess.V) < 2e-3
    assert shift(lap.V) > 0.05
    assert np.abs(hess.V[:, 2] - hess.V[:, 2].mean()).mean() < 0.3 * np.abs(V[:, 2]).mean()


def test_targets_that_would_break_the_topology_are_refused(tmp_path, capsys):
    from pipeline.cli import main

    # a face count below the minimum is a config error before any work ...
    assert main(["run", "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", "coarsen.target_faces=4"]) == 2
    assert "greater than or equal to 20" in capsys.readouterr().err
    # ... and an edge length that leaves only a handful of faces names the longest usable length
    assert main(["run", "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", "coarsen.target_edge_length=100"]) == 2
    err = capsys.readouterr().err.strip()
    assert "use at most" in err and err.count("\n") == 0
    longest = float(err.split("use at most ")[1].split()[0])
    assert main(["run", "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", f"coarsen.target_edge_length={longest * 0.9}"]) == 0
    import json
    faces = json.loads((tmp_path / "default" / "manifest.json").read_text())["stages"]["coarsen"]["metrics"]["faces"]
    assert faces >= coarsen.MIN_FACES


def test_a_target_above_the_input_says_so_and_null_keeps_the_resolution(tmp_path, capsys):
    """A face target above the input's count remeshes it up to the target and the run says so in a
    note (kept with the cached result); with refine_below_target off it cleans the mesh only and says
    that; target_faces: null keeps the input's resolution without a note."""
    import json

    from pipeline.cli import main
    from tests.meshdata import MESHES

    hemi = str(MESHES / "hemisphere.obj")
    assert main(["run", "--input", hemi, "--until", "coarsen", "--out", str(tmp_path / "r"), "--quiet",
                 "--set", "coarsen.target_faces=400"]) == 0
    assert "note: coarsen: the input has 50 faces, fewer than the 400 asked for, so it was remeshed" in \
        capsys.readouterr().err
    rec = json.loads((tmp_path / "r" / "default" / "manifest.json").read_text())["stages"]["coarsen"]
    assert abs(rec["metrics"]["faces"] - 400) <= 40 and rec["notes"]
    off = ["--set", "coarsen.refine_below_target=false"]
    assert main(["run", "--input", hemi, "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", "coarsen.target_faces=10000000", *off]) == 0
    err = capsys.readouterr().err
    assert "note: coarsen: the input has 50 faces, no more than target_faces = 10,000,000" in err
    rec = json.loads((tmp_path / "default" / "manifest.json").read_text())["stages"]["coarsen"]
    assert rec["metrics"]["faces"] == 50 and rec["notes"]
    assert main(["run", "--input", hemi, "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", "coarsen.target_faces=10000000", *off]) == 0        # cached: the note is still shown
    assert "note: coarsen:" in capsys.readouterr().err
    assert main(["run", "--input", hemi, "--until", "coarsen", "--out", str(tmp_path), "--quiet",
                 "--set", "coarsen.target_faces=null"]) == 0
    assert "note:" not in capsys.readouterr().err
    rec = json.loads((tmp_path / "default" / "manifest.json").read_text())["stages"]["coarsen"]
    assert rec["metrics"]["faces"] == 50


@pytest.mark.parametrize("name", ["bunny.obj", "mountain.obj", "hemisphere.obj", "cone.obj", "spot.obj", "torus"])
def test_input_signature_from_the_loading_report_is_the_computed_one(name, tmp_path):
    """The stage takes the input's topology from read_mesh's report instead of recomputing it on
    millions of faces: it must be what topology_signature computes (a torus and a two-part mesh: genus, components)."""
    from pipeline.geometry.core.topology import topology_signature
    from tests.meshdata import torus

    path = MESHES / name
    if name == "torus":
        Vt, Ft = torus()
        Vt = np.concatenate([Vt, Vt + [10.0, 0, 0]])
        Ft = np.concatenate([Ft, Ft + len(Vt) // 2])
        path = tmp_path / "two_tori.obj"
        path.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in Vt.tolist())
                        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in Ft.tolist()))
    V, F, report = read_mesh(path)
    metrics = {k: v for k, v in report.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    assert coarsen.input_signature(MeshArtifact(V=V, F=F, metrics=metrics)) == topology_signature(F, len(V))
    assert coarsen.input_signature(MeshArtifact(V=V, F=F)) == topology_signature(F, len(V))


def test_a_coarse_mesh_with_needles_or_folds_gets_a_note():
    """poor_result_note counts faces below 1° and edges folded beyond 170° (the dragon's 1,575-face coarse
    mesh had 94 and 95 and the run said nothing); a well-shaped coarse mesh gets no note."""
    s = trimesh.creation.icosphere(3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    assert coarsen.poor_result_note(V, F, {"genus": 0, "boundary_loops": 0}) is None
    Vn = V.copy()
    Vn[F[0, 2]] = 0.5 * (V[F[0, 0]] + V[F[0, 1]]) + 1e-6 * (V[F[0, 2]] - V[F[0, 0]])
    note = coarsen.poor_result_note(Vn, F, {"genus": 0, "boundary_loops": 0})
    assert note is not None and "faces with an angle below 1°" in note and "raise target_faces" in note
    pillow = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2], [0, 2, 1]])
    assert "and 3 edges folded beyond 170°" in coarsen.poor_result_note(*pillow, {"genus": 0, "boundary_loops": 0})


def test_an_edge_length_finer_than_the_input_says_so(tmp_path, capsys):
    """target_edge_length shorter than the input's edges refines the 12-face box to about the face count
    that length gives (4A / (√3 L²)) and says so; with refine_below_target off it is only cleaned and
    the run says that too (it once was, silently)."""
    import json

    from pipeline.cli import main

    box = tmp_path / "box.stl"
    trimesh.creation.box(extents=(2, 1, 0.6)).export(box)
    assert main(["run", "--input", str(box), "--until", "coarsen", "--out", str(tmp_path / "r"), "--quiet",
                 "--set", "coarsen.target_edge_length=0.2"]) == 0
    assert "note: coarsen: the input has 12 faces, fewer than the" in capsys.readouterr().err
    faces = json.loads((tmp_path / "r" / "default" / "manifest.json").read_text())["stages"]["coarsen"]["metrics"]["faces"]
    area = 2 * (2 * 1 + 2 * 0.6 + 1 * 0.6)
    assert abs(faces / (4 * area / (np.sqrt(3) * 0.2 ** 2)) - 1) < 0.15
    assert main(["run", "--input", str(box), "--until", "coarsen", "--out", str(tmp_path / "o"), "--quiet",
                 "--set", "coarsen.target_edge_length=0.1", "--set", "coarsen.refine_below_target=false"]) == 0
    err = capsys.readouterr().err
    assert "note: coarsen: the input has 12 faces, no more than the" in err and "target_edge_length = 0.1" in err


def test_pinholes_and_debris_are_repaired_before_coarsening(tmp_path):
    """A fine sphere with 12 one-face pinholes and a loose 1e-3 triangle: repaired, the coarse mesh is
    one closed part of well-shaped faces and the stage says what it changed; with both repairs off the
    holes survive as 12 tiny loops, with much worse angles around them."""
    s = trimesh.creation.icosphere(subdivisions=5)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    keep = np.ones(len(F), dtype=bool)
    keep[np.random.default_rng(0).choice(len(F), 12, replace=False)] = False
    n = len(V)
    Vd = np.concatenate([V, np.array([[0, 0, 0], [1e-3, 0, 0], [0, 1e-3, 0]]) + [2.0, 0, 0]])
    Fd = np.concatenate([F[keep], [[n, n + 1, n + 2]]])
    context = StageContext(workdir=tmp_path, quiet=True)
    art = coarsen.run({"input": MeshArtifact(V=Vd, F=Fd)}, coarsen.Config(target_faces=800), context)
    m = art.metrics
    assert m["holes_filled"] == 12 and m["parts_dropped"] == 1 and m["boundary_loops"] == 0
    assert m["min_angle_deg"] >= 25 and m["hausdorff_over_diag"] < 0.005
    assert any("dropped 1 loose part " in t and "filled 12 holes" in t for t in context.notes), context.notes
    kept = run_stage(Vd, Fd, tmp_path, target_faces=800, fill_holes_below=0, min_part_area_share=0)
    assert kept.metrics["boundary_loops"] == 13 and kept.metrics["holes_filled"] == 0
    assert kept.metrics["min_angle_deg"] < m["min_angle_deg"] - 10


def test_a_thin_walled_bowl_keeps_its_outer_side(tmp_path):
    """A bowl whose wall is a tenth of a coarse edge thick: by default the coarse mesh follows its
    outer side only (every face turned away from the centre, one boundary loop where the rim was, no
    folds) and the stage says so; with thin_walls: keep both sides stay, and the coarse faces fold
    onto each other where the remesher cannot hold the sides apart."""
    from pipeline.geometry.core.quantities import dihedral_angles, face_normals
    from tests.pipeline.geometry.test_thin_walls import hollow_cap

    V, F, _ = hollow_cap(subdivisions=3)
    context = StageContext(workdir=tmp_path, quiet=True)
    art = coarsen.run({"input": MeshArtifact(V=V, F=F)}, coarsen.Config(target_faces=200), context)
    m = art.metrics
    assert m["thin_wall_share"] > 0.9 and 0.45 < m["wall_area_dropped_share"] < 0.52
    assert m["boundary_loops"] == 1 and m["boundary_loops_in"] == 1
    outward = np.einsum("ij,ij->i", art.V[art.F].mean(axis=1), face_normals(art.V, art.F))
    assert np.all(outward > 0)
    assert np.nanmax(np.abs(np.degrees(dihedral_angles(art.V, art.F)))) < 90
    assert any("thin-walled" in t and "coarsen.thin_walls: keep" in t for t in context.notes), context.notes
    both = run_stage(V, F, tmp_path, target_faces=200, thin_walls="keep")
    assert both.metrics["wall_area_dropped_share"] == 0 and both.metrics["boundary_loops"] == 0
    assert np.sum(np.abs(np.degrees(dihedral_angles(both.V, both.F))) > coarsen.FOLD_DEG) > 0


def test_a_thin_closed_plate_is_kept_whole_and_the_notes_say_why_it_folds(tmp_path):
    """A closed plate a sixth of a coarse edge thick (both sides face outwards, nothing is an inner
    side): nothing is dropped and the note says both sides were kept, not that an inner side was; the
    coarse mesh folds across the thin rims, and the note on that names thin parts and asks for more
    faces, with no talk of handles or holes the closed genus-0 plate does not have."""
    import trimesh

    box = trimesh.creation.box(extents=[3.0, 2.0, 0.02])
    context = StageContext(workdir=tmp_path, quiet=True)
    art = coarsen.run({"input": MeshArtifact(V=np.asarray(box.vertices), F=np.asarray(box.faces))},
                      coarsen.Config(target_faces=1500), context)
    m = art.metrics
    assert m["thin_wall_share"] > 0.9 and m["wall_area_dropped_share"] == 0
    thin = [t for t in context.notes if "wall thinner than" in t]
    assert len(thin) == 1 and "both are kept" in thin[0] and "dropped" not in thin[0], context.notes
    folded = [t for t in context.notes if "does not fit into" in t]
    assert len(folded) == 1 and "thin plates" in folded[0] and "handles" not in folded[0], context.notes


def test_a_small_handle_is_closed_before_coarsening(tmp_path):
    """A sphere with a tunnel a fifth of its radius across, coarsened to 500 faces (edges ~0.24): kept,
    the coarse mesh squeezes the handle into a few faces folded over each other (an edge beyond 150°,
    the develop stage's fold), which the flow cannot unfold; closed first (the default), the coarse
    mesh is a sphere without folds, and the stage says what it changed and how to keep it."""
    from pipeline.geometry.core.quantities import dihedral_angles
    from pipeline.geometry.core.topology import topology_signature
    from tests.pipeline.geometry.test_handles import sphere_with_a_small_handle

    V, F = sphere_with_a_small_handle()
    context = StageContext(workdir=tmp_path, quiet=True)
    art = coarsen.run({"input": MeshArtifact(V=V, F=F)}, coarsen.Config(target_faces=500), context)
    assert art.metrics["handles_closed"] == 1 and 0 < art.metrics["handle_size_max_closed"] <= 2
    assert topology_signature(art.F, len(art.V)) == (True, True, 0, 0, 1)
    assert np.nanmax(np.abs(np.degrees(dihedral_angles(art.V, art.F)))) < 90
    assert art.metrics["min_angle_deg"] >= 20
    assert any("closed 1 handle of the input" in t and "close_handles_below: 0" in t for t in context.notes), \
        context.notes
    kept = run_stage(V, F, tmp_path, target_faces=500, close_handles_below=0)
    assert kept.metrics["handles_closed"] == 0 and topology_signature(kept.F, len(kept.V))[3] == 1
    assert np.nanmax(np.abs(np.degrees(dihedral_angles(kept.V, kept.F)))) > 150
