"""flatten stage: isometric nets of synthetic developable shapes, glued edges, overlap removal, cracks,
LSCM baseline, artifact contract, determinism and awkward input."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.core.quantities import angle_defect
from tests.pipeline.geometry.test_bff import (apply_cut, capped_prism, cone_rays, cut_cone, cut_cylinder,
                                              flat_disk, square_torus)

from stages import flatten


def cut_artifact(V, F, src, seam=None):
    fields = {"source_vertex": np.asarray(src, dtype=np.int64)}
    if seam is not None:
        fields["seam"] = np.asarray(seam, dtype=np.uint8)
    return MeshArtifact(V=V, F=F, vertex_fields=fields)


def run(art, tmp_path, **cfg):
    return flatten.run({"cut": art}, flatten.Config(**cfg), StageContext(workdir=tmp_path, quiet=True))


def check_contract(out):
    """Partner table is an involution between copies of the same developed edge, loops are consistent."""
    be, bp = out.arrays["boundary_edges"], out.arrays["boundary_piece"]
    off, row = out.arrays["loop_offsets"], out.arrays["partner_row"]
    part = out.arrays["boundary_partner"]
    src = out.vertex_fields["source_vertex"]
    P = int(out.metrics["pieces"])
    assert len(off) == P + 1 and off[-1] == len(be)
    assert np.array_equal(np.bincount(out.face_fields["piece"], minlength=P) > 0, np.ones(P, bool))
    g = row >= 0
    assert np.array_equal(row[row[g]], np.flatnonzero(g))
    assert np.array_equal(src[be[g, 0]], src[be[row[g], 1]]) and np.array_equal(src[be[g, 1]], src[be[row[g], 0]])
    assert np.array_equal(part[g, 0], bp[row[g]]) and np.array_equal(off[part[g, 0]] + part[g, 1], row[g])
    assert (part[~g] == -1).all()
    for p in range(P):  # each loop is closed and counter-clockwise in the plane
        loop = be[off[p]:off[p + 1]]
        assert np.array_equal(loop[:, 1], np.roll(loop[:, 0], -1))
        uv = out.vertex_fields["uv"][loop[:, 0]]
        assert 0.5 * np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1]) > 0
    assert out.vertex_fields["uv"].shape == (len(out.V), 2)
    assert len(out.arrays["fold_edges"]) == len(out.arrays["fold_angle"])


def assert_isometric(m):
    assert m["flipped_triangles"] == 0
    assert m["area_distortion_max"] <= 1e-4, m["area_distortion_max"]
    assert m["stretch_max"] <= 1.0001, m["stretch_max"]
    assert m["seam_mismatch_max"] <= 1e-9
    assert m["overlap_area_fraction"] == 0
    assert m["unresolved_pieces"] == 0


SHAPES = {
    "cylinder": lambda: cut_cylinder(),
    "cone": lambda: cut_cone(cone_rays(), np.linspace(0.2, 1.5, 6)),
    "capped_prism": lambda: apply_cut(*capped_prism()),
    "square_torus": lambda: apply_cut(*square_torus()),
}


@pytest.mark.parametrize("shape", list(SHAPES))
def test_developable_shapes_flatten_isometrically(tmp_path, shape):
    V, F, src = SHAPES[shape]()
    out = run(cut_artifact(V, F, src), tmp_path)
    assert_isometric(out.metrics)
    assert out.metrics["smallest_piece_faces"] >= 20
    check_contract(out)
    # every original boundary edge (of the uncut mesh) is a piece boundary edge without a partner
    from pipeline.geometry.core.topology import boundary_edges
    original = {tuple(sorted(e)) for e in boundary_edges(src[F]).tolist()}
    be, row = out.arrays["boundary_edges"], out.arrays["partner_row"]
    sv = out.vertex_fields["source_vertex"]
    lone = {tuple(sorted(e)) for e in sv[be[row < 0]].tolist()}
    assert lone == original
    # true lengths: the total UV area is the 3-D area
    from pipeline.geometry.parameterization.overlap import signed_uv_areas
    from pipeline.geometry.core.quantities import face_areas
    assert np.isclose(signed_uv_areas(out.vertex_fields["uv"], out.F).sum(), face_areas(V, F).sum(), rtol=1e-9)
    if shape == "capped_prism":  # every corner of the box bends; folds carry the signed dihedral
        assert len(out.arrays["fold_edges"]) > 0
        assert np.allclose(np.abs(out.arrays["fold_angle"]), np.pi / 2, atol=1e-9) or \
            (np.abs(out.arrays["fold_angle"]) > 0).all()


@pytest.mark.parametrize("split_method", ["mincut", "voronoi"])
def test_excess_cone_is_split_until_overlap_free(tmp_path, split_method):
    V, F, src = cut_cone(cone_rays(k=48, half_angle=1.2, wave=0.6, waves=4), np.linspace(0.3, 2.0, 8))
    naive = run(cut_artifact(V, F, src), tmp_path, remove_overlaps=False)
    assert naive.metrics["overlap_area_fraction"] > 0.01
    out = run(cut_artifact(V, F, src), tmp_path, split_method=split_method)
    assert out.metrics["pieces"] >= 2 and out.metrics["splits"] >= 1
    assert out.metrics["smallest_piece_faces"] >= 20
    assert_isometric(out.metrics)
    check_contract(out)


@pytest.mark.parametrize("split_method", ["mincut", "voronoi"])
def test_cut_stage_torus_net_is_overlap_free_after_splitting(tmp_path, split_method):
    from stages import cut
    V, F, _ = square_torus(n=16, R=1.6, sub=2)
    dev = MeshArtifact(V=V, F=F, vertex_fields={"energy": np.abs(angle_defect(V, F)),
                                                "ruling": np.tile([1.0, 0, 0], (len(V), 1))})
    ctx = StageContext(workdir=tmp_path, quiet=True)
    c = cut.run({"develop": dev}, cut.Config(epsilon=1e-6, drop_lowest_fraction=0), ctx)
    naive = run(c, tmp_path, remove_overlaps=False)
    assert naive.metrics["overlap_area_fraction"] > 0.01  # the naive net overlaps itself
    out = run(c, tmp_path, split_method=split_method)
    assert out.metrics["splits"] >= 1 and out.metrics["smallest_piece_faces"] >= 20
    assert_isometric(out.metrics)
    check_contract(out)


def slit_disk():
    """A flat disk cut along a path from the boundary to an interior vertex near the centre."""
    P, F = flat_disk(n=200, seed=1)
    V = np.c_[P, np.zeros(len(P))]
    E, _ = unique_edges(F)
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    G = sp.coo_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V),) * 2).tocsr()
    centre = int(np.argmin(np.linalg.norm(P, axis=1)))
    _, pred = csgraph.dijkstra(G, directed=False, indices=centre, return_predecessors=True)
    path, v = [0], 0            # vertex 0 is on the boundary circle
    while v != centre:
        v = int(pred[v])
        path.append(v)
    return apply_cut(V, F, list(zip(path[:-1], path[1:]))), len(path) - 1


def test_cracks_in_flat_regions_are_glued(tmp_path):
    (V, F, src), slit_edges = slit_disk()
    out = run(cut_artifact(V, F, src), tmp_path)
    assert out.metrics["cracks_glued"] == slit_edges - 1 or out.metrics["cracks_glued"] == slit_edges
    assert (out.arrays["partner_row"] >= 0).sum() <= 2  # at most the last edge pair at the rim is left
    assert_isometric(out.metrics)
    kept = run(cut_artifact(V, F, src), tmp_path, reglue_cracks=False)
    assert kept.metrics["cracks_glued"] == 0 and (kept.arrays["partner_row"] >= 0).sum() == 2 * slit_edges
    assert_isometric(kept.metrics)


def test_curved_piece_closes_with_matching_glue(tmp_path):
    V, F, src = cut_cone(cone_rays(k=24, wave=0.15), np.linspace(0.2, 1.5, 6))
    rng = np.random.default_rng(0)
    V = V + 0.03 * rng.standard_normal(V.shape)
    V = V[src]  # keep copies together
    # a noisy, non-developable piece: this is about closure and glue, so its distortion is kept as it
    # is (resolve: false) rather than split away (the resolution step is tested on thin limbs below)
    out = run(cut_artifact(V, F, src), tmp_path, cut_cones_above=None, resolve=False)
    m = out.metrics
    assert m["turning_error_max"] < 1e-9 and m["seam_mismatch_max"] <= 1e-9
    assert m["flipped_triangles"] == 0 and m["overlap_area_fraction"] == 0
    assert m["abs_K_p99"] > 0 and m["stretch_max"] > 1.0001  # not developable: some distortion
    check_contract(out)


def test_lscm_baseline(tmp_path):
    V, F, src = cut_cylinder()
    out = run(cut_artifact(V, F, src), tmp_path, method="lscm")
    assert out.metrics["stretch_max"] < 1 + 1e-6 and out.metrics["flipped_triangles"] == 0
    V, F, src = cut_cone(cone_rays(k=24, wave=0.15), np.linspace(0.2, 1.5, 6))
    out = run(cut_artifact(V, F, src), tmp_path, method="lscm")
    assert out.metrics["flipped_triangles"] == 0 and out.metrics["seam_mismatch_max"] < 0.2
    check_contract(out)


def test_scale_units_and_components(tmp_path):
    V1, F1, s1 = cut_cylinder()
    V2, F2, s2 = cut_cone(cone_rays(), np.linspace(0.2, 1.5, 6))
    V = np.vstack([V1, V2 + [5, 0, 0]])
    F = np.vstack([F1, F2 + len(V1)])
    src = np.r_[s1, s2 + len(V1)]
    out = run(cut_artifact(V, F, src), tmp_path, scale=10.0)
    assert out.metrics["pieces"] == 2
    assert_isometric(out.metrics)
    from pipeline.geometry.parameterization.overlap import signed_uv_areas
    from pipeline.geometry.core.quantities import face_areas
    assert np.isclose(signed_uv_areas(out.vertex_fields["uv"], out.F).sum(), 100 * face_areas(V, F).sum())
    check_contract(out)


def test_open_sheet_without_seams_flattens_as_is(tmp_path):
    P, F = flat_disk()
    V = np.c_[P, 0.3 * P[:, 0]]  # a tilted flat sheet
    out = run(MeshArtifact(V=V, F=F), tmp_path)
    assert out.metrics["pieces"] == 1 and (out.arrays["partner_row"] == -1).all()
    assert_isometric(out.metrics)


def test_outline_turning_of_a_flat_disk_is_that_of_its_polygon(tmp_path):
    # flat_disk's outline is a regular 40-gon: every outline vertex turns by 360° / 40 = 9°
    pts, F = flat_disk()
    V = np.c_[pts, np.zeros(len(pts))]
    m = run(cut_artifact(V, F, np.arange(len(V))), tmp_path).metrics
    assert m["pieces"] == 1
    assert abs(m["outline_turn_mean_deg"] - 9.0) <= 1e-6 and m["outline_turn_over_30_share"] == 0.0


def test_closed_mesh_is_rejected_with_a_clear_message(tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="topological disk|cut"):
        run(MeshArtifact(V=s.vertices, F=s.faces), tmp_path)


def test_deterministic_roundtrip_and_preview(tmp_path):
    V, F, src = cut_cone(cone_rays(k=48, half_angle=1.2, wave=0.6, waves=4), np.linspace(0.3, 2.0, 8))
    a = run(cut_artifact(V, F, src), tmp_path)
    b = run(cut_artifact(V, F, src), tmp_path)
    assert a.equals(b)
    a.save(tmp_path / "art")
    assert MeshArtifact.load(tmp_path / "art").equals(a)
    flatten.preview(a, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000


# --------------------------------------------------------------------------- stretch refinement


def cone_disk(slope=0.35, n=400, seed=3):
    """A flat random disk lifted onto the cone z = slope·r about its most central vertex: developable
    except at that apex (angle defect ≈ 0.39 rad) and for the chords of the triangles. Returns (V, F, apex)."""
    P, F = flat_disk(n=n, seed=seed)
    apex = int(np.argmin(np.linalg.norm(P, axis=1)))
    return np.c_[P, slope * np.linalg.norm(P - P[apex], axis=1)], F, apex


def chord_cut(V, F, x0=0.3):
    """The disk cut into two glued pieces along an edge path between the boundary points near
    (x0, ±√(1 − x0²)), running through vertices with x > x0 − 0.1 (away from the apex)."""
    from pipeline.geometry.core.topology import boundary_vertex_mask

    E, _ = unique_edges(F)
    E = E[(V[E, 0] > x0 - 0.1).all(axis=1)]
    n = len(V)
    G = sp.coo_matrix((np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1), (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    bm = boundary_vertex_mask(F, n)
    y = np.sqrt(1 - x0 ** 2)
    a, b = (int(np.argmin(np.where(bm, np.linalg.norm(V[:, :2] - q, axis=1), np.inf))) for q in ([x0, y], [x0, -y]))
    _, pred = csgraph.dijkstra(G, directed=False, indices=a, return_predecessors=True)
    path, v = [b], b
    while v != a:
        v = int(pred[v])
        path.append(v)
    return apply_cut(V, F, list(zip(path[:-1], path[1:])))


def on_boundary(out, vertex):
    """Whether a developed vertex lies on a piece boundary of the flatten artifact."""
    be = out.arrays["boundary_edges"]
    return bool(np.isin(np.flatnonzero(out.vertex_fields["source_vertex"] == vertex), be).any())


def piece_local_uv(out):
    """Corner UVs of every face before the layout's translation (the rotation depends on the piece only)."""
    return out.vertex_fields["uv"][out.F] - out.arrays["piece_offset"][out.face_fields["piece"]][:, None, :]


def test_stretch_limit_cuts_the_cone_vertex_and_meets_the_limit(tmp_path):
    V, F, apex = cone_disk()
    art = cut_artifact(V, F, np.arange(len(V)))
    off = run(art, tmp_path, cut_cones_above=None, stretch_limit=None)
    assert off.metrics["stretch_max"] > 1.2 and not on_boundary(off, apex)   # BFF spreads the cone as e^u
    out = run(art, tmp_path, cut_cones_above=None)
    m = out.metrics
    assert m["stretch_cuts"] >= 1 and on_boundary(out, apex)               # the cut reaches the apex
    assert m["stretch_max"] <= 1.05 and m["stretch_over_limit_pieces"] == 0
    assert m["stretch_p95"] < off.metrics["stretch_p95"]
    assert m["flipped_triangles"] == 0 and m["overlap_area_fraction"] == 0 and m["unresolved_pieces"] == 0
    assert m["smallest_piece_faces"] >= 20 and m["seam_mismatch_max"] <= 1e-9
    check_contract(out)
    # a stricter limit than the chords of the triangles allow, without the resolution step: every kept
    # change lowered the maximum, nothing is clamped or faked, and the pieces left over the limit are counted
    strict = run(art, tmp_path, cut_cones_above=None, stretch_limit=1.0001, max_stretch_cuts=5, resolve=False)
    assert strict.metrics["stretch_max"] < off.metrics["stretch_max"] and strict.metrics["stretch_cuts"] <= 5
    assert strict.metrics["stretch_over_limit_pieces"] >= 1
    assert strict.metrics["smallest_piece_faces"] >= 20


def test_refinement_reflattens_only_the_changed_piece(tmp_path):
    V, F, apex = cone_disk()
    Vc, Fc, src = chord_cut(V, F)
    art = cut_artifact(Vc, Fc, src)
    # (the two pieces would be joined again once the cone is cut: joining is tested on its own above;
    # the outline fairing after it changes the chord seam, so both pieces: tested in test_fairing.py)
    base = run(art, tmp_path, cut_cones_above=None, stretch_limit=None, fair_outlines=False)
    out = run(art, tmp_path, cut_cones_above=None, join_pieces=False, fair_outlines=False)
    assert base.metrics["pieces"] == 2 and out.metrics["pieces"] == 2
    assert out.metrics["stretch_cuts"] >= 1 and out.metrics["stretch_max"] <= 1.05
    pb = base.face_fields["piece"]
    apex_piece = pb[np.flatnonzero((src[Fc] == apex).any(axis=1))[0]]
    other = pb != apex_piece
    assert 20 <= other.sum() < len(Fc) / 2
    # the piece without the cone keeps its UVs (up to round-off of the layout's centring) ...
    assert np.abs(piece_local_uv(out)[other] - piece_local_uv(base)[other]).max() <= 1e-12
    # ... it was flattened once: every face once, then the cone piece again for each kept change
    extra = out.metrics["faces_flattened"] - base.metrics["faces_flattened"]
    assert extra > 0 and extra % int((~other).sum()) == 0
    # and the glued chord still matches exactly
    assert out.metrics["seam_mismatch_max"] <= 1e-9
    check_contract(out)


THIN_LIMBS_CONFIG = """
name: limbs
coarsen: {target_faces: 800, remesh_iterations: 4}
develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 120}
    - {energy: cov, optimizer: lbfgs, max_iterations: 60, defect_weight: 10, defect_cutoff: 1.0,
       defect_smoothing: 1.0e-4, seam_energy: 0.007, seam_defect: 0.03}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.01
  seam_min_size: 5
  snap_cutoff: 1.0
  snap_seam_energy: 0.007
  snap_seam_defect: 0.03
  snap_max_move: 0.01
cut: {measure: angle_defect, epsilon: 0.001}
"""


@pytest.fixture(scope="module")
def thin_limbs_cut(tmp_path_factory):
    """The cut stage's artifact of a body with five thin limbs after a short develop schedule (the
    hard case of organic scans: a surface still far from developable on the limbs)."""
    import subprocess
    import sys

    import trimesh

    from pipeline.artifacts import load_artifact
    from tests.meshdata import thin_limbed_body

    folder = tmp_path_factory.mktemp("limbs")
    trimesh.Trimesh(*thin_limbed_body(), process=False).export(folder / "limbs.obj")
    (folder / "limbs.yaml").write_text(THIN_LIMBS_CONFIG)
    proc = subprocess.run([sys.executable, "-m", "pipeline.cli", "run", str(folder / "limbs.yaml"), "--input",
                           str(folder / "limbs.obj"), "--out", str(folder / "out"), "--quiet", "--until", "cut"],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    return load_artifact(folder / "out" / "limbs" / "cut" / "artifact")


def test_thin_limbs_flatten_overlap_free_within_the_stretch_limit(tmp_path, thin_limbs_cut):
    out = run(thin_limbs_cut, tmp_path)
    m = out.metrics
    # whether the refinement alone gets there depends on round-off of the flow (a change of 1e-14 in
    # an energy moves the cut); when it does not, the resolution step must have closed the gap (the
    # resolution is exercised deterministically by the noisy cone below)
    kept = run(thin_limbs_cut, tmp_path, resolve=False)
    if kept.metrics["stretch_over_limit_pieces"] or kept.metrics["unresolved_pieces"]:
        assert m["resolution_edits"] + m["shattered_faces"] >= 1
    assert m["stretch_max"] <= 1.05 and m["stretch_over_limit_pieces"] == 0
    assert m["overlap_area_fraction"] == 0 and m["flipped_triangles"] == 0 and m["unresolved_pieces"] == 0
    assert m["seam_mismatch_max"] <= 1e-9
    check_contract(out)
    # the metrics are of the UVs written out: recompute the stretch of every face from them
    uv = piece_local_uv(out)
    V = out.V[out.F]
    e3 = np.stack([np.linalg.norm(V[:, (i + 1) % 3] - V[:, i], axis=1) for i in range(3)], axis=1)
    e2 = np.stack([np.linalg.norm(uv[:, (i + 1) % 3] - uv[:, i], axis=1) for i in range(3)], axis=1)
    assert (e2 / e3).max() <= 1.05 + 1e-9 and (e3 / e2).max() <= 1.05 + 1e-9


def test_developable_strips_are_joined_into_one_piece_unless_they_fold_too_much(tmp_path):
    # a faceted cylinder (24 facets: 15° between neighbours) cut open, then cut into four strips along
    # generators: their union is a disk that unrolls isometrically, so joining puts it back in one piece
    nt, nz = 24, 6
    V, F, source = cut_cylinder(nt=nt, nz=nz)
    pairs = [(j * (nz + 1) + k, j * (nz + 1) + k + 1) for j in (6, 12, 18) for k in range(nz)]
    Vc, Fc, parent = apply_cut(V, F, pairs)
    art = cut_artifact(Vc, Fc, source[parent])
    apart = run(art, tmp_path, join_pieces=False)
    assert apart.metrics["pieces"] == 4 and apart.metrics["pieces_joined"] == 0
    out = run(art, tmp_path)
    assert out.metrics["pieces"] == 1 and out.metrics["pieces_joined"] == 3
    assert_isometric(out.metrics)
    check_contract(out)
    # the strips fold by 15° at their shared generators: a limit below that keeps them apart
    stiff = run(art, tmp_path, join_max_fold_deg=10.0)
    assert stiff.metrics["pieces"] == 4 and stiff.metrics["pieces_joined"] == 0


def test_a_piece_left_unresolved_stops_the_run_with_a_message_naming_it(tmp_path, monkeypatch):
    from pipeline.errors import StageResultError
    from pipeline.geometry.parameterization import refine

    V, F, src = cut_cone(cone_rays(k=24, wave=0.15), np.linspace(0.2, 1.5, 6))
    V = (V + 0.03 * np.random.default_rng(0).standard_normal(V.shape))[src]
    # without its last resort (single triangles) the resolution cannot bring this noisy piece within
    # the limit; the stage stops and names the piece, where it is and what to change
    monkeypatch.setattr(refine, "shatter_piece", lambda *a: False)
    with pytest.raises(StageResultError, match=r"flatten: piece \d+ \(\d+ faces, around \(.*\) in model units\) "
                       r"still stretches by 1\.\d+ > stretch_limit 1\.05.*flatten\.resolve: false"):
        run(cut_artifact(V, F, src), tmp_path, cut_cones_above=None)
    # with it, every piece ends within the limit
    monkeypatch.undo()
    m = run(cut_artifact(V, F, src), tmp_path.parent, cut_cones_above=None).metrics
    assert m["stretch_max"] <= 1.05 and m["shattered_faces"] >= 1 and m["overlap_area_fraction"] == 0
