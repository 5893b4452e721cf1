"""strips stage: contract, metrics on exact developables, options, preview, the real develop output."""

import numpy as np
import pytest
from pydantic import ValidationError

from pipeline.artifacts import MeshArtifact, load_artifact
from pipeline.engine import StageContext
from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.rulings.planarize import strip_quad_points
from pipeline.geometry.rulings.traced_strips import quad_mesh_distance
from pipeline.geometry.rulings.strip_tables import DEVIATION_GRID
from stages import strips
from tests import ruled_meshes as rm


def run(V, F, tmp_path, **cfg):
    cfg.setdefault("dihedral_tol_deg", 1e-3)
    return strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(**cfg), StageContext(workdir=tmp_path))


def test_cylinder_metrics_and_arrays(tmp_path):
    V, F = rm.cylinder(k=32, rows=4)
    art = run(V, F, tmp_path)
    m = art.metrics
    assert m["rulings"] == 32 and m["strips"] == 32 and m["patches"] == 1
    assert m["strip_area_share"] == pytest.approx(1.0)
    # the strip quads are the mesh's own facets: their area is the mesh's, and they lie on it
    assert m["strip_quad_area_share"] == pytest.approx(1.0, rel=1e-12) and m["strip_deviation_max"] < 1e-12
    assert m["planarity_error_max"] < 1e-12 and m["straightness_error_max"] < 1e-12
    a = art.arrays
    assert a["ruling_ptr"][-1] == len(a["ruling_vertices"]) == 32 * 5
    assert a["patch_ptr"].tolist() == [0, 33] and bool(a["patch_closed"][0])
    # every ruling is a generator: its chain vertices share x, y
    for r in range(32):
        c = a["ruling_vertices"][a["ruling_ptr"][r]:a["ruling_ptr"][r + 1]]
        assert np.ptp(V[c, 0]) < 1e-12 and np.ptp(V[c, 1]) < 1e-12
    E, _ = unique_edges(F)
    assert len(a["edge_kind"]) == len(E) and (a["edge_kind"] == 1).sum() == 32 * 4
    assert np.all(art.face_fields["patch"] == 0) and np.all(art.face_fields["is_strip"])
    # the exact mesh needs no traced ruling (auto mode traces only where no edge strip lies)
    assert m["traced_patches"] == 0 and not a["ruling_traced"].any() and not a["patch_traced"].any()
    assert np.array_equal(a["ruling_end_vertices"][:, 0], [a["ruling_vertices"][a["ruling_ptr"][r]] for r in range(32)])


def test_round_trip_determinism_and_preview(tmp_path):
    V, F = rm.cylinder_cone(k=24, rows=3)
    a1, a2 = run(V, F, tmp_path), run(V, F, tmp_path)
    assert a1.equals(a2)            # bit for bit: no wall time inside an artifact
    a1.save(tmp_path / "art")
    assert load_artifact(tmp_path / "art").equals(a1)
    strips.preview(a1, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000
    assert list(tmp_path.glob("*.step")) == []  # the strips stage writes no files
    assert a1.metrics["patches"] == 2 and a1.metrics["seam_edges"] == 24


@pytest.mark.parametrize("facing", [1.0, -1.0])
def test_preview_draws_rulings_strongly_only_on_faces_turned_to_the_viewer(tmp_path, monkeypatch, facing):
    """An open folded sheet turned towards (``facing`` 1) or away from (-1) the preview's viewer: its
    rulings are all drawn strongly or all faintly (on an empty set of front rulings the preview used to
    fail, and it tested the faces against a view other than the one it drew)."""
    from mpl_toolkits.mplot3d import art3d
    from scipy.spatial.transform import Rotation

    from pipeline.geometry.core.quantities import face_normals
    from pipeline.reports.preview import view_direction

    V, F = rm.folded_sheet()
    R, _ = Rotation.align_vectors([facing * view_direction()], [face_normals(V, F).mean(axis=0)])
    V = R.apply(V)
    assert (facing * face_normals(V, F) @ view_direction() > 0).all()
    art = run(V, F, tmp_path)
    drawn = []

    class Recording(art3d.Line3DCollection):
        def __init__(self, segments, *args, **kwargs):
            if kwargs.get("zorder") == 5:             # the ruling overlay (the seams have none)
                drawn.append((len(segments), kwargs["colors"][0][3] > 0.5))
            super().__init__(segments, *args, **kwargs)

    monkeypatch.setattr(art3d, "Line3DCollection", Recording)
    strips.preview(art, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000
    P, ptr = art.arrays["ruling_points"], art.arrays["ruling_point_ptr"]
    segments = len(P) - (len(ptr) - 1)
    assert segments > 0 and drawn == [(segments, facing > 0)]   # one collection: strong, or faint


def test_planar_polygons_with_outlines(tmp_path):
    V, F = rm.capped_prism(n=6, rows=3)
    a = run(V, F, tmp_path).arrays
    assert len(a["polygon_region"]) == 2 and a["polygon_loop_ptr"].tolist() == [0, 1, 2]
    assert np.diff(a["loop_vertex_ptr"]).tolist() == [6, 6]  # each cap outlined by the hexagon
    for i in range(2):
        loop = a["loop_vertices"][a["loop_vertex_ptr"][i]:a["loop_vertex_ptr"][i + 1]]
        assert np.ptp(V[loop, 2]) == 0
    assert np.allclose(a["polygon_area"], 6 * np.sqrt(3) / 4) and a["polygon_planarity"].max() < 1e-12
    V, F = rm.folded_sheet()
    m = run(V, F, tmp_path, planar_patches=False).metrics
    assert m["planar_polygons"] == 2 and m["planar_polygon_area_share"] + m["strip_area_share"] == pytest.approx(1)


def test_large_planar_regions_get_patches_of_parallel_rulings(tmp_path):
    """The folded sheet's two end panels (planar, 2 x 1 each, bounded by one fold) were planar polygons;
    with planar_patches each is a patch of parallel rulings in its plane, strips planar to rounding,
    rulings in order (never crossing), and the edge patches between the folds are the same as before."""
    V, F = rm.folded_sheet()
    off = run(V, F, tmp_path, planar_patches=False)
    on = run(V, F, tmp_path)
    assert off.metrics["strip_area_share"] == pytest.approx(0.5)
    assert on.metrics["strip_area_share"] > 0.9 and on.metrics["planar_polygons"] == 0
    assert on.metrics["patches"] == off.metrics["patches"] + 2
    ke = int(off.metrics["edge_rulings"])
    assert np.array_equal(on.arrays["ruling_ends"][:ke], off.arrays["ruling_ends"][:ke])
    a = on.arrays
    ptr = a["patch_ptr"]
    for p in range(int(off.metrics["patches"]), len(ptr) - 1):
        ids = a["patch_rulings"][ptr[p]:ptr[p + 1]]
        ends = a["ruling_ends"][ids]
        d = ends[:, 1] - ends[:, 0]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        assert np.abs(np.abs(d @ d[0]) - 1).max() < 1e-9                       # parallel
        P = ends.reshape(-1, 3) - ends.reshape(-1, 3).mean(axis=0)
        assert np.linalg.svd(P, compute_uv=False)[2] < 1e-9                    # in one plane
        mid = ends.mean(axis=1)
        t = (mid - mid[0]) @ np.cross(np.linalg.svd(P)[2][2], d[0])     # across the rulings, in the plane
        assert np.all(np.diff(t) > 0) or np.all(np.diff(t) < 0)                # ordered across: no crossing
    assert on.metrics["planarity_error_max"] < 1e-9


def test_options(tmp_path):
    V, F = rm.capped_prism(n=6, rows=3)
    assert run(V, F, tmp_path).metrics["patches"] == 6
    assert run(V, F, tmp_path, dihedral_tol_deg=None).metrics["traced_patches"] == 0   # caps stay polygons
    assert run(V, F, tmp_path, crease_deg=90).metrics["patches"] == 1
    flat = run(V, F, tmp_path, dihedral_tol_deg=80)
    assert flat.metrics["rulings"] == 0 and flat.metrics["strip_area_share"] == 0
    with pytest.raises(ValidationError):
        strips.Config(dihedral_tol=1.0)
    with pytest.raises(ValidationError):
        strips.Config(dihedral_tol_deg=-1)
    assert strips.INPUTS == ("develop",)


def test_default_tolerance_keeps_exact_rulings(tmp_path):
    V, F = rm.cylinder(k=32, rows=4)  # generators bend 11.25°: far above the scale default
    art = run(V, F, tmp_path, dihedral_tol_deg=None)
    assert art.metrics["rulings"] == 32 and 0.05 <= art.metrics["dihedral_tol_deg"] <= 5


def test_noise_lowers_coverage_but_is_reported(tmp_path):
    """Small noise (1e-3 of the radius) is below the scale default: the same 32 generators, with the
    noise showing up as planarity / straightness error (without planarize; with it, as the quads'
    planarity before the projection and the moves that made them planar); larger noise breaks rulings
    into seams and the coverage drops (reported, not hidden)."""
    V, F = rm.cylinder(k=32, rows=4)
    rng = np.random.default_rng(0)
    noisy = V + rng.normal(scale=1e-3, size=V.shape)
    small = run(noisy, F, tmp_path, dihedral_tol_deg=None, planarize=False).metrics
    assert small["rulings"] == 32 and small["strip_area_share"] == pytest.approx(1.0)
    assert 1e-4 < small["planarity_error_max"] < 1e-2 and small["straightness_error_rel_max"] < 1e-2
    flat = run(noisy, F, tmp_path, dihedral_tol_deg=None).metrics
    assert flat["quad_planarity_max_before"] == pytest.approx(small["quad_planarity_max"])
    assert small["quad_planarity_max"] > 1e-4
    assert flat["planarize_move_max"] > 1e-4 and flat["planarity_error_max"] < 1e-9
    big = run(V + rng.normal(scale=5e-3, size=V.shape), F, tmp_path, dihedral_tol_deg=None).metrics
    assert big["strip_area_share"] < 0.9 and big["seam_edges"] > 0 and big["vertices_seam"] > 0


def _with_field(V, F, ruling, energy):
    return MeshArtifact(V=V, F=F, vertex_fields={"ruling": ruling, "energy": energy})


def test_residual_bends_across_the_ruling_field_are_flat(tmp_path):
    """Noise bends every edge of a cylinder a little; with the develop stage's ruling field (the
    generators, z) the misaligned small bends are residual: all 32 generators come back as rulings of
    one patch, strips cover the surface, and the noise is reported as planarity error. Without a
    field, or at vertices above residual_energy, nothing changes: short edge and traced patches."""
    V, F = rm.cylinder(k=32, rows=10)   # quads wider than tall: diagonals are far from the generators
    V = V + np.random.default_rng(0).normal(scale=3e-3, size=V.shape)
    z = np.tile([0.0, 0.0, 1.0], (len(V), 1))

    def metrics(art, **cfg):
        cfg.setdefault("dihedral_tol_deg", None)
        return strips.run({"develop": art}, strips.Config(**cfg), StageContext(workdir=tmp_path)).metrics

    plain = metrics(MeshArtifact(V=V, F=F))     # the noise breaks the edge chains into many short patches
    assert plain["edges_residual"] == 0 and plain["patches"] > 5 and plain["strip_area_share"] < 0.95
    assert metrics(_with_field(V, F, z, np.zeros(len(V))))["edges_residual"] == 0   # off by default
    m = metrics(_with_field(V, F, z, np.zeros(len(V))), residual_alignment_deg=25)
    assert m["edges_residual"] > 0 and m["rulings"] == 32 and m["strip_area_share"] == pytest.approx(1.0)
    assert m["patches"] == 1 and m["strip_area_share"] > plain["strip_area_share"]
    assert 1e-3 < m["planarity_error_max"] < 5e-2   # the residual bends are not hidden
    curved = metrics(_with_field(V, F, z, np.ones(len(V))), residual_alignment_deg=25)   # energies above residual_energy
    assert curved["edges_residual"] == 0 and curved["strip_area_share"] == plain["strip_area_share"]


def test_residual_bends_never_swallow_a_crease(tmp_path):
    """A cylinder continued by a cone: the circular seam bends 26.6° (more than crease_deg), across the
    rulings, so it stays a seam even where the energy says developable; the two patches stay apart."""
    V, F = rm.cylinder_cone(k=24, rows=3)
    gen = np.where(V[:, 2:3] <= 1.0 + 1e-9, [[0.0, 0.0, 1.0]], 0.0)
    cone = V[:, 2] > 1.0 + 1e-9
    apex = np.array([0.0, 0.0, 3.0])
    d = apex - V[cone]
    gen[cone] = d / np.linalg.norm(d, axis=1, keepdims=True)
    res = strips.run({"develop": _with_field(V, F, gen, np.zeros(len(V)))},
                     strips.Config(dihedral_tol_deg=1e-3, residual_alignment_deg=25), StageContext(workdir=tmp_path))
    plain = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(dihedral_tol_deg=1e-3),
                       StageContext(workdir=tmp_path))
    assert res.metrics["patches"] == plain.metrics["patches"] >= 2 and res.metrics["edges_residual"] == 0
    assert res.metrics["strip_area_share"] == pytest.approx(plain.metrics["strip_area_share"])
    # the guard is what keeps it: with crease_deg above the seam's bend, the seam would count as residual
    loose = strips.run({"develop": _with_field(V, F, gen, np.zeros(len(V)))},
                       strips.Config(dihedral_tol_deg=1e-3, residual_alignment_deg=25, crease_deg=30),
                       StageContext(workdir=tmp_path))
    assert loose.metrics["edges_residual"] >= 24


@pytest.fixture(scope="module")
def spot_developed(bundled_run):
    """The bundled example's develop artifact (the session's default run)."""
    return load_artifact(bundled_run / "develop" / "artifact")


def test_real_develop_output(tmp_path, spot_developed):
    art = strips.run({"develop": spot_developed}, strips.Config(), StageContext(workdir=tmp_path))
    m = art.metrics
    assert m["rulings"] > 50 and m["patches"] > 5
    assert 0.02 < m["strip_area_share"] <= 1.0
    assert m["planarity_error_over_diag"] < 1e-2
    assert "ruling" in art.vertex_fields
    # the traced rulings follow the develop stage's ruling field (smallest-eigenvalue direction)
    assert m["ruling_field_angle_mean_deg"] < 10.0
    # the flowed mesh is only approximately developable: most strips are traced, and they cover a
    # part of the developable area (share reported; about a quarter on spot)
    assert m["traced_patches"] > 5 and m["strip_area_share"] > 0.15 and m["developable_area_covered"] > 0.2
    assert m["traced_straightness_rel_max"] <= 0.1
    # no strip lies farther from the mesh than the limit (library default: a quarter of the spacing,
    # the mean edge length), measured again on the strips as stored
    V, F, a = spot_developed.V, spot_developed.F, art.arrays
    limit = 0.25 * np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean()
    _, X, quads = strip_quad_points(a)
    again = quad_mesh_distance(MeshDistance(V, F), X[quads], samples=DEVIATION_GRID)
    assert np.array_equal(again, a["strip_deviation"]) and again.max() <= limit
    assert m["strip_deviation_max"] == again.max() and m["strips"] == len(quads)
    D = art.arrays["ruling_direction"]
    assert np.allclose(np.linalg.norm(D, axis=1), 1.0)


def test_traced_rulings_where_no_ruling_is_an_edge(tmp_path):
    """An irregularly triangulated half cylinder: bent edges do not chain into rulings (method edges
    finds almost nothing), the traced rulings cover it, run along the generators and end on the
    surface; arrays and face fields are consistent."""
    V, F = rm.random_cylinder(80, 32)
    auto = run(V, F, tmp_path, dihedral_tol_deg=None)
    edges = run(V, F, tmp_path, dihedral_tol_deg=None, method="edges")
    m = auto.metrics
    assert edges.metrics["strip_area_share"] < 0.2 and m["strip_area_share"] > 0.95
    assert m["developable_area_covered"] > 0.95 and m["traced_patches"] >= 1 and m["traced_rulings"] > 30
    a = auto.arrays
    tr = a["ruling_traced"]
    assert tr.sum() == m["traced_rulings"] and np.all(a["ruling_end_vertices"][tr] == -1)
    e = a["ruling_ends"][tr]
    u = e[:, 1] - e[:, 0]
    ang = np.degrees(np.arccos(np.abs(u[:, 2]) / np.linalg.norm(u, axis=1)))
    assert np.median(ang) < 0.3 and np.percentile(ang, 90) < 1.5
    r = np.linalg.norm(e[..., :2], axis=-1)
    assert np.abs(r - 1).max() < 3e-3 and e[..., 2].min() > -1e-2 and e[..., 2].max() < 2 + 1e-2
    ptr, P = a["ruling_point_ptr"], a["ruling_points"]
    assert np.allclose(P[ptr[:-1]], a["ruling_ends"][:, 0]) and np.allclose(P[ptr[1:] - 1], a["ruling_ends"][:, 1])
    patch, strip = auto.face_fields["patch"], auto.face_fields["strip"]
    assert np.array_equal(patch >= 0, strip >= 0)
    pp = a["patch_ptr"]
    for p in np.flatnonzero(a["patch_traced"]):
        first = pp[p] - p
        own = strip[patch == p]
        assert own.min() >= first and own.max() < first + (pp[p + 1] - pp[p]) - 1
    strips.preview(auto, tmp_path / "traced.png")
    assert (tmp_path / "traced.png").stat().st_size > 1000


def test_traced_method_recovers_exact_rulings(tmp_path):
    """On an exact ruling-aligned cylinder the traced rulings are the generators (the one-ring field
    is exact there and the constant-normal refinement keeps it)."""
    V, F = rm.cylinder(k=32, rows=4)
    t = run(V, F, tmp_path, dihedral_tol_deg=None, method="traced")
    assert t.metrics["edge_patches"] == 0 and t.metrics["strip_area_share"] > 0.95
    e = t.arrays["ruling_ends"][t.arrays["ruling_traced"]]
    u = e[:, 1] - e[:, 0]
    assert np.allclose(np.abs(u[:, 2]) / np.linalg.norm(u, axis=1), 1.0, atol=1e-9)


def test_merged_strips_renumbers_the_second_set_and_keeps_the_first_on_shared_faces():
    from pipeline.geometry.rulings.patches import merged_strips
    from pipeline.geometry.rulings.traced_strips import TracedStrips

    a = TracedStrips(patches=["p0", "p1"], face_patch=np.array([0, 1, -1, -1, 1]),
                     face_strip=np.array([0, 2, -1, -1, 0]), spines=["s"], stats={"patches": 2, "spines": 1},
                     allowed=np.array([1, 1, 0, 0, 1], bool), defect=np.zeros(3))
    b = TracedStrips(patches=["q0"], face_patch=np.array([-1, 0, 0, 0, -1]), face_strip=np.array([-1, 5, 1, 3, -1]),
                     spines=[], stats={"patches": 1, "regions": 4}, allowed=np.array([0, 1, 1, 1, 0], bool))
    m = merged_strips(a, b)
    assert m.patches == ["p0", "p1", "q0"] and m.spines == ["s"]
    assert m.face_patch.tolist() == [0, 1, 2, 2, 1] and m.face_strip.tolist() == [0, 2, 1, 3, 0]
    assert m.stats == {"patches": 3, "spines": 1, "regions": 4} and m.allowed.all() and m.defect is a.defect


def test_ruling_spacing_in_millimetres_on_the_part(tmp_path):
    """``trace_spacing_mm`` is the spacing on the part at ``diagonal_mm``: the same strips as the
    spacing in mesh units it converts to, the same strips (scaled) on the same part modelled at three
    times the size, and the rulings that far apart.  Both spacings at once are refused."""
    from pipeline.geometry.core.quantities import mm_per_unit

    V, F = rm.random_cylinder(40, 16)
    mm = mm_per_unit(V, 120.0)
    assert mm == pytest.approx(120.0 / np.linalg.norm(np.ptp(V, axis=0))) and mm_per_unit(V, None) == 1.0
    in_mm = run(V, F, tmp_path, dihedral_tol_deg=None, trace_spacing_mm=15.0, diagonal_mm=120.0)
    in_units = run(V, F, tmp_path, dihedral_tol_deg=None, trace_spacing=15.0 / mm)
    assert in_mm.metrics == in_units.metrics and in_mm.metrics["traced_rulings"] > 4
    assert np.array_equal(in_mm.arrays["ruling_ends"], in_units.arrays["ruling_ends"])
    assert in_mm.info["spacing_diagonal_mm"] == 120.0 and in_mm.info["trace_spacing"] == pytest.approx(15.0 / mm)
    big = run(3.0 * V, F, tmp_path, dihedral_tol_deg=None, trace_spacing_mm=15.0, diagonal_mm=120.0)
    assert big.metrics["traced_rulings"] == in_mm.metrics["traced_rulings"]
    assert np.allclose(big.arrays["ruling_ends"], 3.0 * in_mm.arrays["ruling_ends"], atol=1e-9)
    # neighbouring traced rulings of a patch lie one spacing apart on the part: the distance in mm from
    # each ruling's midpoint to its neighbour's line (the generators are parallel; chord ≈ arc here)
    a = in_mm.arrays
    ends = a["ruling_ends"]
    gaps = []
    for p in np.flatnonzero(a["patch_traced"]):
        ids = a["patch_rulings"][a["patch_ptr"][p]:a["patch_ptr"][p + 1]]
        A, B = ends[ids, 0], ends[ids, 1]
        u = (B - A) / np.linalg.norm(B - A, axis=1, keepdims=True)
        gaps += list(np.linalg.norm(np.cross(0.5 * (A + B)[1:] - A[:-1], u[:-1]), axis=1) * mm)
    assert len(gaps) > 3 and np.allclose(gaps, 15.0, rtol=0.05)
    with pytest.raises(ValidationError, match="not both"):
        strips.Config(trace_spacing=0.1, trace_spacing_mm=5.0)


def test_a_full_irregular_cylinder_is_traced_through_its_defect_noise(tmp_path):
    """All the way round, an irregular cylinder's inscribed triangles carry a defect noise over
    ``trace_defect`` at a third of its vertices; counted as seams they cut the traced rulings short
    (39 % cover in 50 patches, rulings a median 1.6° off).  Only defects that stand out of their
    neighbourhood are seams: the strips cover the cylinder along its generators (its samples are
    twice as far apart round it as the half cylinder's above, so the rulings are less exact)."""
    V, F = rm.random_cylinder(80, 32, arc=2 * np.pi)
    art = run(V, F, tmp_path, dihedral_tol_deg=None)
    m = art.metrics
    assert m["strip_area_share"] > 0.9 and m["strip_quad_area_share"] > 0.75
    e = art.arrays["ruling_ends"][art.arrays["ruling_traced"]]
    u = e[:, 1] - e[:, 0]
    ang = np.degrees(np.arccos(np.abs(u[:, 2]) / np.linalg.norm(u, axis=1)))
    assert len(ang) > 50 and np.median(ang) < 1.0 and np.percentile(ang, 90) < 4.0 and m["patches"] < 30


EXACT_DEVELOPABLES = {"cylinder": lambda: rm.random_cylinder(80, 32), "cone": lambda: rm.random_cone(80, 32),
                      "tangent": lambda: rm.random_developable("tangent"),
                      "wave": lambda: rm.random_developable("wave")}


@pytest.mark.parametrize("kind", list(EXACT_DEVELOPABLES))
def test_irregular_exact_developables_are_one_patch_and_one_sewn_ruled_face(tmp_path, kind):
    """Issue 15's exact developables, triangulated irregularly (no ruling is a mesh edge), through the
    default strips and milling stages: the field patch of the whole surface (its level sets are the
    rulings, extended to the ends) is one patch covering at least 98 % of it, its rulings a median
    under 0.5° off the true ones (every one under 1.5°: the per-face field keeps a ~1° error on the
    tangent developable, whose bend fades towards its far rail), and milling reads it back from STEP
    as one valid shell of one face, twist under 0.1°, over 97 % of the area (its union cover the same:
    one face overlaps nothing).  Without the field
    patches (tracing alone) the cone needs several patches."""
    from stages import milling

    V, F = EXACT_DEVELOPABLES[kind]()
    s = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(), StageContext(workdir=tmp_path))
    m, a = s.metrics, s.arrays
    assert m["patches"] == 1 and m["strip_area_share"] >= 0.98
    ends = a["ruling_ends"][a["patch_rulings"]]
    u = ends[:, 1] - ends[:, 0]
    true = rm.developable_ruling(kind, ends.mean(axis=1))
    err = np.degrees(np.arccos(np.clip(np.abs(np.sum(u * true, axis=1)) / np.linalg.norm(u, axis=1), 0, 1)))
    assert len(err) >= 25 and np.median(err) < 0.5 and err.max() < 1.5
    work = tmp_path / "files"
    work.mkdir()
    mm = milling.run({"strips": s}, milling.Config(), StageContext(workdir=work)).metrics
    assert mm["step_valid"] == 1 and mm["step_faces"] == 1 and mm["step_shells"] == 1
    assert mm["step_twist_max_deg"] <= 0.1 and mm["step_area_share"] > 0.97
    # one patch: nothing overlaps, so the union cover agrees with the summed area (to the sampling)
    assert m["strip_union_share"] == pytest.approx(m["strip_quad_area_share"], abs=0.015)
    assert mm["step_union_share"] == pytest.approx(mm["step_area_share"], abs=0.015)
    if kind == "cone":
        traced = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(field_patch_min_area=None),
                            StageContext(workdir=tmp_path))
        assert traced.metrics["patches"] > 3


def test_a_closed_cylinder_field_run_does_not_lay_its_meeting_ends_twice(tmp_path):
    """All the way round an irregular cylinder the level-set run comes back to its start (where the
    field's level values jump); its two end rulings are extended only while they keep half a step
    from every ruling laid, so no strip bridges the jump twisted (it had, by 4.4° in the STEP file)
    and the STEP faces do not overlap (their area had exceeded the mesh's)."""
    from stages import milling

    V, F = rm.random_cylinder(80, 32, arc=2 * np.pi)
    s = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(), StageContext(workdir=tmp_path))
    assert s.metrics["strip_area_share"] > 0.95
    work = tmp_path / "files"
    work.mkdir()
    m = milling.run({"strips": s}, milling.Config(), StageContext(workdir=work)).metrics
    assert m["step_valid"] == 1 and m["step_twist_max_deg"] < 0.1
    assert 0.95 < m["step_area_share"] < 1.0


def test_strips_planarize_cannot_make_planar_are_taken_out(tmp_path):
    """On an irregular half cylinder with waves along it (doubly curved: the traced strips are up to
    2 % off planar before planarize) and a move cap too small for any quad, planarize leaves the quads
    as they were; the stage takes out every strip left over 1 % (the milling target: every quad
    planar within 1 %) and counts them.  With the default cap it takes out fewer."""
    V, F = rm.random_cylinder(80, 32)
    V[:, :2] *= (1.0 + 0.05 * np.sin(2 * np.pi * V[:, 2]))[:, None]
    tiny = run(V, F, tmp_path, dihedral_tol_deg=None, planarize_max_move=1e-9).metrics
    assert tiny["quad_planarity_max_before"] > 1e-2 and tiny["planarize_released"] > 0
    assert tiny["strips_non_planar"] > 0 and tiny["quad_planarity_max"] <= 1e-2
    ok = run(V, F, tmp_path, dihedral_tol_deg=None).metrics
    assert ok["strips_non_planar"] < tiny["strips_non_planar"] and ok["quad_planarity_max"] <= 1e-2
