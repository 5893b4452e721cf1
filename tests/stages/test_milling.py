"""milling stage: ruled B-spline surfaces, STEP/IGES round trip, flank toolpath, gouge and twist reports."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.interpolate import BSpline, make_interp_spline

from pipeline.artifacts import MeshArtifact, load_artifact
from pipeline.engine import StageContext
from pipeline.fabrication.cl_program import escape_candidates
from pipeline.fabrication.occ_export import quiet_stdout, read_step_report
from pipeline.fabrication.ruled_surface import fit_ruled_patch, ruling_offset_from_mesh, shared_parameters, strip_patch_rails
from pipeline.geometry.rulings.edge_strips import extract_strips, patch_rails
from stages import milling, strips
from tests import ruled_meshes as rm


def strips_of(V, F, tmp_path, **cfg):
    cfg.setdefault("dihedral_tol_deg", 1e-3)
    return strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(**cfg), StageContext(workdir=tmp_path))


def mill(V, F, tmp_path, strips_cfg=None, **cfg):
    work = tmp_path / "files"
    work.mkdir(parents=True, exist_ok=True)
    s = strips_of(V, F, tmp_path, **(strips_cfg or {}))
    return s, milling.run({"strips": s}, milling.Config(**cfg), StageContext(workdir=work)), work


def read_csv(path):
    """``(header, moves, data)`` of a CL CSV: the move names and the numeric columns after them."""
    rows = [l for l in path.read_text().splitlines() if not l.startswith("#")]
    head = rows[0].split(",")
    moves = [r.split(",")[0] for r in rows[1:]]
    data = np.array([[float(x) for x in r.split(",")[1:]] for r in rows[1:]]).reshape(len(moves), len(head) - 1)
    return head, moves, data


def cut_rows(path):
    """The cut rows of a CL CSV as ``(patch, ruling, u, tip (n,3), axis (n,3), penetration)``."""
    _, moves, data = read_csv(path)
    d = data[np.array(moves) == "cut"]
    return d[:, 0].astype(int), d[:, 1].astype(int), d[:, 2], d[:, 3:6], d[:, 6:9], d[:, 9]


@pytest.mark.parametrize("name,kw", [("cylinder", dict(k=100, rows=3)), ("cone", dict(k=100, rows=3)),
                                     ("tangent_developable", dict(k=100, rows=3)),
                                     ("generalised_cylinder", dict(k=100, rows=3))])
def test_exact_developables_at_100_rulings(tmp_path, name, kw):
    V, F = getattr(rm, name)(**kw)
    # mesh units are mm; a cutter small against the part (a 3 mm one would swallow these 2 mm parts)
    s, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.02, extension_mm=0.05)
    m = art.metrics
    assert m["surfaces"] >= 1 and m["rulings"] >= 90
    assert m["twist_max_deg"] <= 0.1
    assert m["ruling_offset_max_mm"] <= 1e-3  # the surface contains the mesh rulings
    assert m["axis_direction_error_max_rad"] <= 1e-9
    assert m["penetration_max_rel"] <= 1e-6
    assert m["step_valid"] == 1 and m["step_faces"] == m["surfaces"] == m["step_bspline_faces"]
    assert m["step_v_degree_1_faces"] == m["surfaces"] and m["step_iso_straightness_mm"] < 1e-9
    assert m["step_shells"] == 1 and m["local_gouge_positions"] == 0 and m["global_gouge_positions"] == 0
    # read back from the file: one face, twist on it within 0.1°, its area that of the strips (which
    # leave out at most the end triangles), every free edge on the mesh boundary, all of it milled
    assert m["step_twist_max_deg"] <= 0.1 and m["step_free_edges_off_boundary"] == 0
    assert abs(m["step_area_share"] - s.metrics["strip_area_share"]) < 5e-3 and m["step_area_share"] > 0.97
    assert m["collision_positions"] == 0 and m["millable_share"] == pytest.approx(1.0)
    # the surface stays within its strips up to the chord sagitta of the rails
    assert m["deviation_max_mm"] < 2e-3 * np.linalg.norm(np.ptp(V, axis=0))
    assert sorted(art.info["files"]) == ["surfaces.iges", "surfaces.step", "toolpath.apt", "toolpath.csv"]


def _cone_distance(P, apex=np.array([0.0, 0.0, 3.0]), radius=1.0):
    """Distance of points to the cone through ``apex`` and the circle of ``radius`` at z = 0."""
    h = apex[2]
    rho, z = np.linalg.norm(P[:, :2], axis=1), P[:, 2]
    # in the (rho, z) half plane the cone is the line from (0, h) to (radius, 0)
    n = np.array([h, radius]) / np.hypot(h, radius)
    return np.abs((rho - 0.0) * n[0] + (z - h) * n[1])


@pytest.mark.parametrize("name,surface", [("random_cylinder", lambda P: np.abs(np.linalg.norm(P[:, :2], axis=1) - 1)),
                                          ("random_cone", _cone_distance)])
def test_traced_patches_of_irregular_developables(tmp_path, name, surface):
    """No ruling is a mesh edge: the traced patches mill as developable ruled surfaces — planar-quad
    strips (linear rails), twist under 2°, cutter axes on the rulings, the tool touching along them —
    and the surfaces stay on the true surface to within the mesh's own chordal error."""
    V, F = getattr(rm, name)(80, 32)
    s, art, work = mill(V, F, tmp_path, strips_cfg={"dihedral_tol_deg": None})
    m = art.metrics
    assert s.metrics["traced_patches"] >= 1 and s.metrics["strip_area_share"] > 0.95
    assert m["step_valid"] == 1 and m["step_faces"] == m["surfaces"] == m["step_bspline_faces"]
    assert m["step_v_degree_1_faces"] == m["surfaces"]
    surface_traced = s.arrays["patch_traced"][[q["patch"] for q in art.info["per_patch"]]]
    assert np.all(art.arrays["surface_degree"][surface_traced] == 1)       # traced patches: linear rails
    assert m["patches_folded"] == 0 and m["axis_direction_error_max_rad"] <= 1e-9 and m["penetration_max_rel"] <= 1e-6
    # (a few short chains of bent edges line up by chance into edge "rulings"; their strips may twist
    # more and are reported as such)
    traced = [q for q in art.info["per_patch"] if s.arrays["patch_traced"][q["patch"]]]
    tw = np.array([q["twist_deg"] for q in traced])
    assert tw.max() < 2.0 and tw.mean() < 1.0
    scale = m["mm_per_unit"]
    sag = surface(V[F].mean(axis=1)).max() * scale            # the mesh's distance to the true surface
    assert max(q["deviation_mm"] for q in traced) < 1.5 * sag and m["deviation_max_mm"] < 3 * sag
    a = art.arrays
    for i in range(int(m["surfaces"])):       # sample every surface: it lies on the true surface
        poles_a = a["surface_poles_a_mm"][a["surface_pole_ptr"][i]:a["surface_pole_ptr"][i + 1]]
        poles_b = a["surface_poles_b_mm"][a["surface_pole_ptr"][i]:a["surface_pole_ptr"][i + 1]]
        t = a["surface_knots"][a["surface_knot_ptr"][i]:a["surface_knot_ptr"][i + 1]]
        deg = int(a["surface_degree"][i])
        u = np.linspace(t[deg], t[-deg - 1], 60)
        for v in (0.0, 0.5, 1.0):
            P = (1 - v) * BSpline(t, poles_a, deg)(u) + v * BSpline(t, poles_b, deg)(u)
            assert surface(P / scale).max() * scale < 2.5 * sag


def test_cl_file_format_and_tool_contact(tmp_path):
    V, F = rm.cylinder(k=100, rows=3)
    s, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.5, extension_mm=0.25)
    head, moves, data = read_csv(work / "toolpath.csv")
    assert head == ["move", "patch", "ruling", "u", "x", "y", "z", "i", "j", "k", "penetration_mm"]
    assert "UNVERIFIED" in (work / "toolpath.csv").read_text().splitlines()[0]
    # from outside the convex cylinder nothing collides: one run cuts every position, in rail order
    assert art.metrics["collision_positions"] == 0 and art.metrics["cut_positions"] == art.metrics["tool_positions"]
    assert moves == ["link", "down", "approach"] + ["cut"] * int(art.metrics["tool_positions"]) + ["retract", "up"]
    _, _, u, tip, axis, pen = cut_rows(work / "toolpath.csv")
    assert np.allclose(u, art.arrays["cl_u"], rtol=0, atol=1e-9) and np.all(pen <= 0.01)
    assert np.allclose(np.linalg.norm(axis, axis=1), 1.0, atol=1e-11)
    assert np.allclose(np.abs(axis[:, 2]), 1.0, atol=1e-11)  # along the generators
    # tip: 0.25 past the rim of rail A (either end of the generators), 0.5 outside the radius-1 cylinder
    rim = tip[:, 2] + 0.25 * axis[:, 2]
    assert np.allclose(rim, rim[0], atol=1e-9) and min(abs(rim[0]), abs(rim[0] - 2.0)) < 1e-9
    assert np.allclose(np.hypot(tip[:, 0], tip[:, 1]), 1.5, atol=2e-4)
    # at the mesh rulings the axis is the mesh ruling direction to 1e-9 rad
    arr = art.arrays
    d = extract_strips(V, F, np.radians(1e-3))
    A, B = patch_rails(V, d, d.patches[0])
    u = shared_parameters(A, B)
    at = np.isin(arr["cl_u"], u)
    assert at.sum() == len(u)
    mesh_dir = (B - A) / np.linalg.norm(B - A, axis=1, keepdims=True)
    ang = np.arctan2(np.linalg.norm(np.cross(arr["cl_axis"][at], mesh_dir), axis=1),
                     np.einsum("ij,ij->i", arr["cl_axis"][at], mesh_dir))
    assert ang.max() <= 1e-9
    # approach / retract: 5 mm off the surface along the tool-side normal (outwards), from / to the sphere
    ax0 = data[moves.index("approach"), 6:9]
    down, first = data[moves.index("down"), 3:6], data[moves.index("approach"), 3:6]
    off = down - first
    assert np.isclose(np.linalg.norm(off), 5.0) and abs(off @ ax0) < 1e-9 and off[:2] @ first[:2] > 0
    apt = (work / "toolpath.apt").read_text().splitlines()
    assert "MULTAX/ON" in apt and "UNITS/MM" in apt and apt[-1] == "FINI" and "UNVERIFIED" in apt[0]
    gotos = [l for l in apt if l.startswith("GOTO/")]
    assert len(gotos) == len(data)
    first_cut = moves.index("cut")
    assert np.allclose([float(x) for x in gotos[first_cut][5:].split(",")], data[first_cut, 3:9], atol=1e-6)
    assert apt.count("RAPID") == 3 and sum(l.startswith("FEDRAT/") for l in apt) == 1


def test_sewn_shell_of_two_patches_and_of_creased_prism(tmp_path):
    V, F = rm.cylinder_cone(k=48, rows=3)
    _, art, work = mill(V, F, tmp_path / "a")
    m = art.metrics
    assert m["surfaces"] == 2 and m["step_faces"] == 2 and m["step_shells"] == 1 and m["free_edges"] == 2
    assert m["step_valid"] == 1
    step = (work / "surfaces.step").read_text()
    assert "AUTOMOTIVE_DESIGN" in step and "SI_UNIT(.MILLI.,.METRE.)" in step.replace(" ", "")  # AP214, mm
    from OCP.IGESControl import IGESControl_Reader
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    with quiet_stdout():
        reader = IGESControl_Reader()
        reader.ReadFile(str(work / "surfaces.iges"))
        reader.TransferRoots()
    ex, faces = TopExp_Explorer(reader.OneShape(), TopAbs_FACE), 0
    while ex.More():
        faces += 1
        ex.Next()
    assert faces == 2
    V, F = rm.capped_prism(n=6, rows=3)
    _, art, _ = mill(V, F, tmp_path / "b")
    m = art.metrics
    assert m["surfaces"] == 6 and m["step_shells"] == 1 and m["free_edges"] == 12 and m["step_valid"] == 1
    assert m["deviation_max_mm"] < 1e-9 and m["twist_max_deg"] < 1e-9  # planar sides, degree-1 rails


def test_twisted_strip_is_reported(tmp_path):
    """A non-developable ruled band (hyperboloid): found as strips at a coarse tolerance and, when the
    strips stage is told to keep twisted strips (any twist, no planarize: planarize cannot flatten
    these quads within its move cap, and the stage takes out what it leaves over 1 % off planar),
    milled with its twist and overcut reported rather than hidden. With the default twist limit the
    strips stage splits the twisted edge patch away instead (it then traces what it can)."""
    V, F = rm.twisted_strip(k=48, rows=4, phi=0.3)
    s, _, _ = mill(V, F, tmp_path / "default", strips_cfg={"dihedral_tol_deg": 8.0})
    assert s.metrics["edge_patches"] == 0
    s, art, _ = mill(V, F, tmp_path, strips_cfg={"dihedral_tol_deg": 8.0, "max_strip_twist_deg": 90.0,
                                                 "planarize": False})
    m = art.metrics
    assert s.metrics["rulings"] == 48 and m["surfaces"] == 1
    assert m["twist_max_deg"] > 5.0 and m["patches_twist_over_1deg"] == 1
    assert m["overcut_max_mm"] > 1e-3
    assert np.all(art.arrays["cl_twist_deg"] > 1.0) and np.all(art.arrays["cl_overcut_mm"] > 0)


def test_gouge_checks(tmp_path):
    """Local: cutting the inside of a radius-1 cylinder with a radius-3 tool gouges at every position
    (concave radius 1 < 3), a radius-0.5 tool does not.  Global: a radius-3 tool inside a hexagonal
    prism (planar sides, no local gouge) runs into the other sides and the caps.  Colliding positions
    are not cut: the CL file then has no moves at all."""
    V, F = rm.cylinder(k=40, rows=3)
    _, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_side="opposite", tool_radius_mm=3.0)
    n = art.metrics["tool_positions"]
    assert art.metrics["local_gouge_positions"] == n and art.metrics["collision_positions"] == n
    assert art.metrics["collision_positions_own"] == n and np.all(art.arrays["cl_collides"])
    _, moves, _ = read_csv(work / "toolpath.csv")
    assert moves == [] and art.metrics["cut_positions"] == 0 and art.metrics["millable_share"] == 0
    _, art, work = mill(V, F, tmp_path / "small", diagonal_mm=None, tool_side="opposite", tool_radius_mm=0.5)
    assert art.metrics["local_gouge_positions"] == 0 and art.metrics["global_gouge_positions"] == 0
    assert art.metrics["collision_positions"] == 0 and art.metrics["millable_share"] == 1.0
    V, F = rm.capped_prism(n=6, rows=3)
    _, art, work = mill(V, F, tmp_path / "prism", diagonal_mm=None, tool_side="opposite", tool_radius_mm=3.0)
    n = art.metrics["tool_positions"]
    assert art.metrics["local_gouge_positions"] == 0 and art.metrics["global_gouge_positions"] == n
    assert art.metrics["collision_positions"] == n and read_csv(work / "toolpath.csv")[1] == []
    _, art, _ = mill(V, F, tmp_path / "prism_out", diagonal_mm=None, tool_radius_mm=3.0, extension_mm=0.1)
    assert art.metrics["global_gouge_positions"] == 0  # from outside a convex prism nothing is in the way
    assert art.metrics["collision_positions"] == 0 and art.metrics["cut_runs"] == 6


def test_shared_parameterisation_keeps_the_rulings(tmp_path):
    """Interpolating each rail at its own chord length misplaces the rulings; one shared list does not."""
    t = np.linspace(0, 3, 30)  # parallel rulings of varying length: the rails' chord lengths differ
    A0 = np.stack([t, 0.4 * np.sin(2 * t), np.zeros_like(t)], 1)
    B0 = A0 + (1.0 + 0.6 * np.sin(3 * t))[:, None] * np.array([0.2, 0.1, 1.0])
    V, F = rm.ruled_grid(A0, B0, 2)
    d = extract_strips(V, F, np.radians(1e-3), crease_tol=np.pi)
    A, B = patch_rails(V, d, max(d.patches, key=lambda p: len(p["rulings"])))
    shared = fit_ruled_patch(A, B)
    assert ruling_offset_from_mesh(shared) < 1e-12
    ua = np.r_[0, np.cumsum(np.linalg.norm(np.diff(A, axis=0), axis=1))]
    ub = np.r_[0, np.cumsum(np.linalg.norm(np.diff(B, axis=0), axis=1))]
    sa, sb = make_interp_spline(ua / ua[-1], A), make_interp_spline(ub / ub[-1], B)
    u = shared.u
    own = sb(u) - sa(u)
    own /= np.linalg.norm(own, axis=1, keepdims=True)
    ref = (B - A) / np.linalg.norm(B - A, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", own, ref), -1, 1)))
    assert ang.max() > 1.0  # independent rails put the spline rulings off the mesh rulings


def test_deterministic_files_and_round_trip(tmp_path):
    V, F = rm.cylinder_cone(k=24, rows=3)
    _, a1, w1 = mill(V, F, tmp_path / "a")
    _, a2, w2 = mill(V, F, tmp_path / "b")
    for f in ("surfaces.step", "surfaces.iges", "toolpath.csv", "toolpath.apt"):
        assert (w1 / f).read_bytes() == (w2 / f).read_bytes(), f
    a1.save(tmp_path / "art")
    assert load_artifact(tmp_path / "art").equals(a1)
    milling.preview(a1, tmp_path / "p.png")
    assert (tmp_path / "p.png").stat().st_size > 1000


def test_no_patches_and_config(tmp_path):
    V, F = rm.cylinder(k=16, rows=2)
    _, art, work = mill(V, F, tmp_path, strips_cfg={"dihedral_tol_deg": 45.0})
    assert art.metrics["surfaces"] == 0 and art.metrics["step_valid"] == 0
    assert (work / "toolpath.csv").exists() and not (work / "surfaces.step").exists()
    with pytest.raises(ValidationError):
        milling.Config(tool_radius=1.0)
    with pytest.raises(ValidationError):
        milling.Config(tool_radius_mm=0)
    assert milling.INPUTS == ("strips",)


def test_bundled_example_end_to_end(bundled_run):
    """The default run through milling: strips cover part of the developed surface (share reported),
    the STEP file opens with OCC, deviations are in mm at the run's scale."""
    run_dir = bundled_run
    s = load_artifact(run_dir / "strips" / "artifact").metrics
    m = load_artifact(run_dir / "milling" / "artifact").metrics
    assert 0 < s["strip_area_share"] <= 1 and s["patches"] == m["patches_in"]
    assert m["surfaces"] > 0 and m["step_faces"] == m["surfaces"] and m["step_valid"] == 1
    assert m["mm_per_unit"] > 0 and np.isfinite(m["deviation_max_mm"]) and m["deviation_max_mm"] > 0
    # usable for flank milling: no folded surface, small twist (traced strips are within 2°; an edge
    # strip that twists more is kept and reported), overcut a fraction of a millimetre
    assert s["traced_patches"] > 0 and s["strip_area_share"] > 0.15
    assert m["patches_folded"] == 0 and m["twist_mean_deg"] < 3.0 and m["overcut_max_mm"] < 0.1
    assert m["deviation_max_mm"] < 3.0
    step = run_dir / "milling" / "files" / "surfaces.step"
    report = read_step_report(step)
    assert report["faces"] == m["surfaces"] and report["shells"] == m["step_shells"] <= m["surfaces"]
    assert m["step_shells"] <= m["patch_groups"] and m["step_faces_per_shell_mean"] >= 1
    # every position checked against the whole model: no cut position enters it by more than 0.01 mm,
    # and the collision-free share and the STEP coverage are reported
    a = load_artifact(run_dir / "milling" / "artifact").arrays
    assert m["cut_penetration_max_mm"] <= 0.01 and m["cut_positions"] <= m["tool_positions"] - m["dropped_positions"]
    assert a["cl_model_penetration_mm"][~a["cl_collides"]].max(initial=0) <= 0.01
    assert a["cl_cut_penetration_mm"][~a["cl_dropped"]].max(initial=0) <= 0.01
    # every colliding position is lifted clear or dropped; a position that does not collide can be
    # dropped too, when the move to its neighbour collides and lifting it for that exceeds max_lift_mm
    # (collision.lifted_spans)
    collides, dropped = a["cl_collides"], a["cl_dropped"]
    assert m["lifted_positions"] == (collides & ~dropped).sum() and m["dropped_positions"] == dropped.sum()
    assert m["lifted_positions"] + (collides & dropped).sum() == m["collision_positions"] and m["lift_max_mm"] <= 0.3
    assert m["millable_share"] >= m["millable_share_unlifted"]
    # every run is reached and left along a way the model stays out of: no approach, retract or link
    # move enters it (run ends with no such way are not cut)
    assert m["link_moves_colliding"] == 0 and m["unreachable_positions"] >= 0
    assert m["cut_positions"] <= m["tool_positions"] - m["dropped_positions"] - m["unreachable_positions"]
    _, cut_u, _, _, pen = cut_rows(run_dir / "milling" / "files" / "toolpath.csv")[1:]
    assert len(cut_u) == m["cut_positions"] and pen.max(initial=0) <= 0.01
    assert 0 <= m["millable_share"] <= 1 and len(a["patch_millable_share"]) == m["surfaces"]
    assert 0 < m["step_area_share"] <= 1 and m["step_twist_max_deg"] >= m["step_twist_mean_deg"] >= 0
    assert 0 < m["step_deviation_max_mm"] < 3.0
    # the default config keeps every strip within 1.5e-3 of the diagonal (0.3 mm at 200 mm) after
    # planarize, and the STEP surfaces through them read back within that
    strips_art = load_artifact(run_dir / "strips" / "artifact")
    V = strips_art.V
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    assert strips_art.arrays["strip_deviation"].max() <= 1.5e-3 * diag
    assert m["step_deviation_max_mm"] <= 0.3 + 1e-6


def test_rail_shared_by_two_patches_is_one_curve(tmp_path):
    """Two developable patches meeting at a seam whose own mid-curve parameterisations differ: the seam
    rail gets one parameter list, so both faces carry the identical B-spline there and sew into one
    shell; fitted on their own the two seam curves are apart by ~1e-3 of the part."""
    V, F = rm.two_generalised_cylinders(k=30, rows=3)
    s, art, _ = mill(V, F, tmp_path)
    m = art.metrics
    assert s.metrics["patches"] == 2 and m["shared_rails"] == 1 and m["shared_rail_conflicts"] == 0
    assert m["surfaces"] == 2 and m["step_shells"] == 1 and m["free_edges"] == 6 and m["step_valid"] == 1
    a = art.arrays
    p0 = slice(a["surface_pole_ptr"][0], a["surface_pole_ptr"][1])
    p1 = slice(a["surface_pole_ptr"][1], a["surface_pole_ptr"][2])
    k0, k1 = a["surface_knots"][a["surface_knot_ptr"][0]:a["surface_knot_ptr"][1]], \
        a["surface_knots"][a["surface_knot_ptr"][1]:a["surface_knot_ptr"][2]]
    assert np.array_equal(k0, k1)
    pairs = [(x, y) for x in (a["surface_poles_a_mm"][p0], a["surface_poles_b_mm"][p0])
             for y in (a["surface_poles_a_mm"][p1], a["surface_poles_b_mm"][p1])]
    assert any(np.array_equal(x, y) for x, y in pairs)  # the seam rail: identical poles
    # the same two patches fitted each on its own parameters
    from scipy.spatial import cKDTree
    own = [fit_ruled_patch(A, B) for _, A, B, _, _, _ in strip_patch_rails(s.arrays)]
    u = np.linspace(0, 1, 4001)
    gaps = [cKDTree(y(u)).query(x(u))[0].max() for x in (own[0].rail_a, own[0].rail_b)
            for y in (own[1].rail_a, own[1].rail_b)]
    assert 1e-4 < min(gaps) < 1e-2


def test_stage_prints_nothing(tmp_path, capfd):
    """OCC's STEP/IGES writers and reader talk on the C++ stdout; the stage silences them."""
    V, F = rm.cylinder(k=24, rows=2)
    mill(V, F, tmp_path)
    out, err = capfd.readouterr()
    assert out == "" and err == ""


# -- collisions, the CL program, shells, coverage ------------------------------------------------------

def cylinder_beside_a_column():
    """A radius-1 cylinder (z 0..2) and, 0.05 from it on the +x side, a separate hexagonal column
    (radius 0.3, z 0.2..1.7): a 0.2 mm cutter milling the cylinder from outside runs into the column
    on the +x side, the column's own sides facing the cylinder run into the cylinder."""
    Vc, Fc = rm.cylinder(k=48, rows=3)
    Vp, Fp = rm.capped_prism(n=6, rows=3)
    Vp = Vp * [0.3, 0.3, 1.0] + [1.35, 0.0, 0.2]
    return np.vstack([Vc, Vp]), np.vstack([Fc, Fp + len(Vc)])


def brute_force_penetration(V, F, tip, axis, length, radius):
    """The model's deepest entry into each cutter against EVERY triangle (no candidate search)."""
    from pipeline.fabrication.collision import axis_distance_in_slab

    T = V[F]
    out = np.zeros(len(tip))
    for i in range(len(tip)):
        n = len(F)
        d = axis_distance_in_slab(np.repeat(tip[i:i + 1], n, 0), np.repeat(axis[i:i + 1], n, 0), np.full(n, length[i]), T)
        out[i] = max(0.0, radius - d.min())
    return out


def sampled_penetration(V, F, tip, axis, length, radius, n=40):
    """The same from dense point samples of the triangles (an independent, slightly low estimate)."""
    a, b = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    keep = a + b <= 1
    W = np.stack([1 - a[keep] - b[keep], a[keep], b[keep]], 1)
    P = np.einsum("sw,fwj->fsj", W, V[F]).reshape(-1, 3)
    out = np.zeros(len(tip))
    for i in range(len(tip)):
        rel = P - tip[i]
        h = rel @ axis[i]
        r = np.linalg.norm(rel - h[:, None] * axis[i], axis=1)
        inside = (h >= 0) & (h <= length[i])
        out[i] = max(0.0, radius - r[inside].min()) if inside.any() else 0.0
    return out


def test_positions_colliding_with_another_part_are_not_cut(tmp_path):
    V, F = cylinder_beside_a_column()
    s, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.2, extension_mm=0.05, clearance_mm=1.0,
                        approach_mm=0.3, max_lift_mm=0.0)       # dropped, not lifted: see the lift tests
    m, a = art.metrics, art.arrays
    n = int(m["tool_positions"])
    assert 0 < m["collision_positions"] < n and m["collision_positions_remote"] > 0
    assert m["collision_positions"] == m["collision_positions_remote"]      # exact developables: only the other part
    # the candidate search misses nothing: the same depths as against every triangle
    tip, axis, length = a["cl_tip_mm"], a["cl_axis"], a["cl_length_mm"]
    bf = brute_force_penetration(V, F, tip, axis, length, 0.2)
    assert np.allclose(bf, a["cl_model_penetration_mm"], rtol=0, atol=1e-12)
    assert np.array_equal(a["cl_collides"], bf > 0.01)
    # on the cylinder the collisions face the column, and the far side is clear
    cyl = a["cl_patch"] == s.face_fields["patch"][0]
    ang = np.arctan2(tip[cyl, 1], tip[cyl, 0])
    assert np.all(a["cl_collides"][cyl][np.abs(ang) < 0.2]) and not np.any(a["cl_collides"][cyl][np.abs(ang) > 1.0])
    # what the CL file cuts: exactly the collision-free positions of runs, none entering the model by > 0.01
    patch, ruling, u, ctip, caxis, pen = cut_rows(work / "toolpath.csv")
    key = {(int(p), round(float(x), 9)): i for i, (p, x) in enumerate(zip(a["cl_patch"], a["cl_u"]))}
    idx = np.array([key[(int(p), round(float(x), 9))] for p, x in zip(patch, u)])
    assert len(idx) == m["cut_positions"] > 0 and not a["cl_collides"][idx].any()
    assert np.allclose(ctip, tip[idx], atol=1e-8) and np.allclose(caxis, axis[idx], atol=1e-11)
    assert bf[idx].max() <= 0.01 and pen.max() <= 0.01 and m["cut_penetration_max_mm"] <= 0.01
    assert sampled_penetration(V, F, ctip, caxis, length[idx], 0.2).max() <= 0.01
    # every collision-free position with a collision-free neighbour in its patch is cut
    ok = ~a["cl_collides"]
    same = a["cl_patch"][1:] == a["cl_patch"][:-1]
    pair = same & ok[1:] & ok[:-1]
    cuttable = np.zeros(n, bool)
    cuttable[1:] |= pair
    cuttable[:-1] |= pair
    assert set(idx.tolist()) == set(np.flatnonzero(cuttable).tolist())
    # the collision-free share of each patch, from the artifact, matches the spans the file cuts
    assert 0 < m["millable_share"] < 1 and np.all((a["patch_millable_share"] >= 0) & (a["patch_millable_share"] <= 1))


def test_cl_moves_between_runs_go_through_the_clearance_sphere(tmp_path):
    V, F = cylinder_beside_a_column()
    _, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.2, extension_mm=0.05, clearance_mm=1.0,
                        approach_mm=0.3)
    _, moves, data = read_csv(work / "toolpath.csv")
    text = (work / "toolpath.csv").read_text()
    centre = 0.5 * (V.max(axis=0) + V.min(axis=0))
    bound = np.linalg.norm(V - centre, axis=1).max()                # the model's bounding sphere about it
    assert f"radius {bound + 1.0:.6f}" in text and art.metrics["clearance_radius_mm"] == pytest.approx(bound + 1.0)
    assert art.metrics["cut_runs"] >= 3
    # the program: per run link (one row per arc step), down, approach, cut..., retract, up
    word = "".join({"link": "L", "down": "D", "approach": "A", "cut": "C", "retract": "R", "up": "U"}[w] for w in moves)
    import re
    assert re.fullmatch(r"(L+DAC{2,}RU)+", word), word
    assert len(re.findall("L+", word)) == art.metrics["cut_runs"]
    a = art.arrays
    key = {(int(p), round(float(x), 9)): i for i, (p, x) in enumerate(zip(a["cl_patch"], a["cl_u"]))}
    cut_idx = [key[(int(r[0]), round(float(r[2]), 9))] if w == "cut" else -1 for w, r in zip(moves, data)]
    tip, axis = data[:, 3:6], data[:, 6:9]
    L = a["cl_length_mm"].max()
    seg = np.linspace(0, 1, 11)
    off_normal = 0
    for i, w in enumerate(moves):
        if w == "link" and i:   # from the previous row (the last up) along chords, the whole cutter outside the
            # model's bounding sphere at every point of the chord, whatever the axis along it
            for t in np.linspace(0, 1, 21):
                p = (1 - t) * tip[i - 1] + t * tip[i]
                for ax in (axis[i - 1], axis[i]):
                    pts = p + np.outer(seg, L * ax)
                    assert np.linalg.norm(pts - centre, axis=1).min() > bound
        if w in ("down", "up"):   # along the tool-side normal of the run's first / last position, same axis
            j = next(cut_idx[k] for k in (range(i + 1, len(moves)) if w == "down" else range(i, -1, -1))
                     if cut_idx[k] >= 0)
            d = (tip[i - 1] - tip[i]) if w == "down" else (tip[i] - tip[i - 1])
            # along the tool-side normal of the run's end, or, where the column is in the way, the
            # first clear one of the other ways out (normal tilted 45° either way, the axis either way)
            ways = escape_candidates(a["cl_normal"][[j]], a["cl_axis"][[j]])[0]
            along = [np.linalg.norm(np.cross(d, c)) < 1e-9 * max(np.linalg.norm(d), 1) and d @ c > 0 for c in ways]
            assert any(along) and np.allclose(axis[i], axis[i - 1])
            off_normal += not along[0]
        if w in ("up",) or (w == "link" and moves[i + 1] == "down"):   # on the sphere: the cutter's middle at
            mid = tip[i] + 0.5 * a["cl_length_mm"][j if w == "up" else cut_idx[i + 3]] * axis[i]  # R + L_max / 2
            assert np.linalg.norm(mid - centre) == pytest.approx(bound + 1.0 + 0.5 * L, abs=1e-9)
    # greedy nearest next: each run's entry (approach point) is the nearest of the runs not cut yet to
    # where the tool left the last one (retract point)
    entry = tip[[i for i, w in enumerate(moves) if w == "down"]]
    exit_ = tip[[i for i, w in enumerate(moves) if w == "retract"]]
    for k in range(len(entry) - 1):
        d = np.linalg.norm(entry[k + 1:] - exit_[k], axis=1)
        assert d[0] <= d.min() + 1e-9
    # the moves' penetration column: the links clear, the rest as measured
    assert data[[i for i, w in enumerate(moves) if w == "link"], 9].max() == 0.0
    assert art.metrics["link_moves_colliding"] == int(((np.array(moves) != "cut") & (data[:, 9] > 0.01)).sum()) == 0
    assert off_normal == art.metrics["run_ends_off_normal"] > 0
    apt = (work / "toolpath.apt").read_text().splitlines()
    assert sum(l.startswith("GOTO/") for l in apt) == len(moves)
    assert apt.count("RAPID") == sum(w in ("link", "down", "up") for w in moves)
    assert sum(l.startswith("$$ patch") for l in apt) == art.metrics["cut_runs"]


def step_shells(path):
    """``(valid, faces per shell, free edges)`` of a STEP file read back with OCC, counted here."""
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE, TopAbs_SHELL
    from OCP.TopExp import TopExp, TopExp_Explorer
    from OCP.TopTools import TopTools_IndexedDataMapOfShapeListOfShape

    with quiet_stdout():
        r = STEPControl_Reader()
        assert r.ReadFile(str(path)) == IFSelect_RetDone
        r.TransferRoots()
    shape = r.OneShape()
    per_shell = []
    ex = TopExp_Explorer(shape, TopAbs_SHELL)
    while ex.More():
        fx, n = TopExp_Explorer(ex.Current(), TopAbs_FACE), 0
        while fx.More():
            n += 1
            fx.Next()
        per_shell.append(n)
        ex.Next()
    emap = TopTools_IndexedDataMapOfShapeListOfShape()
    TopExp.MapShapesAndAncestors_s(shape, TopAbs_EDGE, TopAbs_FACE, emap)
    free = sum(emap.FindFromIndex(i).Size() == 1 for i in range(1, emap.Extent() + 1))
    return bool(BRepCheck_Analyzer(shape).IsValid()), per_shell, free


def test_two_patches_sharing_a_rail_are_one_valid_shell_in_the_step_file(tmp_path):
    V, F = rm.two_generalised_cylinders(k=30, rows=3)
    _, art, work = mill(V, F, tmp_path)
    valid, per_shell, free = step_shells(work / "surfaces.step")
    assert valid and per_shell == [2]
    assert free == 6 == art.metrics["step_free_edges"]       # 2 x 4 edges, the shared rail sewn
    assert art.metrics["step_faces_per_shell_mean"] == 2 and art.metrics["identical_rails"] == 1
    assert art.arrays["surface_group"].tolist() == [0, 0]


def t_junction(k=15, m=7, rows=3):
    """One developable patch above a wave curve and two below it, each along half of the curve (rulings
    in other directions): the upper rail is shared in part by each lower patch."""
    t = np.linspace(0, 3, k)
    c = np.stack([t, 0.5 * np.sin(1.8 * t), np.zeros(k)], 1)
    parts = [rm.ruled_grid(c, c + [0.1, 0.3, 1.0], rows), rm.ruled_grid(c[:m + 1] + [0.0, 0.5, -1.0], c[:m + 1], rows),
             rm.ruled_grid(c[m:] + [0.3, 0.5, -1.0], c[m:], rows)]
    V = np.vstack([p[0] for p in parts])
    F = np.vstack([p[1] + o for p, o in zip(parts, np.cumsum([0] + [len(p[0]) for p in parts[:-1]]))])
    Vu, inv = np.unique(np.round(V, 12), axis=0, return_inverse=True)  # weld the shared curve
    return Vu, inv.ravel()[F]


def test_rail_shared_in_part_sews_with_linear_rails(tmp_path):
    """A rail shared only in part cannot be one cubic curve for both patches (each interpolates its
    own points): the group gets linear rails, one polyline through the common points, and sews into
    one shell; cubic rails fitted on their own stand apart by more than the sewing tolerance."""
    from scipy.spatial import cKDTree

    V, F = t_junction()
    s, art, work = mill(V, F, tmp_path, rail_degree="cubic")
    m = art.metrics
    assert m["surfaces"] == 3 and m["shared_rails_in_part"] == 2 and m["patch_groups"] == 1
    assert np.all(art.arrays["surface_degree"] == 1)
    valid, per_shell, _ = step_shells(work / "surfaces.step")
    assert valid and per_shell == [3]
    scale = m["mm_per_unit"]
    own = [fit_ruled_patch(p.A * scale, p.B * scale, degree=3) for p in strip_patch_rails(s.arrays)]
    u = np.linspace(0, 1, 4001)
    upper = max(range(3), key=lambda i: len(own[i].u))
    gaps = [cKDTree(own[upper].evaluate(u, side)).query(own[j].evaluate(u, other))[0].max()
            for j in range(3) if j != upper for side in (0.0, 1.0) for other in (0.0, 1.0)]
    assert 0.01 < sorted(gaps)[1] < 1.0       # each lower patch's nearest rail: a gap sewing cannot close


def test_step_coverage_is_the_area_of_the_faces_over_the_mesh_area(tmp_path):
    from pipeline.fabrication.ruled_surface import span_areas, surfaces_from_arrays
    from pipeline.geometry.core.quantities import face_areas

    # a closed prism: the six sides are milled, the two hexagonal caps are not
    V, F = rm.capped_prism(n=6, rows=3)
    _, art, _ = mill(V, F, tmp_path / "prism", diagonal_mm=None)
    sides, caps = 6 * 1.0 * 1.5, 2 * 3 * np.sqrt(3) / 2
    assert art.metrics["step_area_share"] == pytest.approx(sides / (sides + caps), rel=1e-9)
    # a cylinder: the area of the STEP face (OCC) against the quadrature of the stored surface
    V, F = rm.cylinder(k=100, rows=3)
    _, art, _ = mill(V, F, tmp_path / "cyl", diagonal_mm=None)
    direct = sum(span_areas(s, np.linspace(0, 1, 401)).sum() for s in surfaces_from_arrays(art.arrays))
    assert direct == pytest.approx(2 * np.pi * 2.0, rel=1e-6)
    assert art.metrics["step_area_mm2"] == pytest.approx(direct, rel=1e-7)
    assert art.metrics["step_area_share"] == pytest.approx(direct / face_areas(V, F).sum(), rel=1e-7)


def test_preview_and_report_figures(tmp_path):
    V, F = cylinder_beside_a_column()
    _, art, _ = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.2, extension_mm=0.05, clearance_mm=1.0)
    milling.preview(art, tmp_path / "p.png")
    listed = milling.figures(art, tmp_path)
    assert (tmp_path / "p.png").stat().st_size > 1000 and len(listed) == 2
    assert all((tmp_path / f).stat().st_size > 1000 for _, f in listed)


def test_lift_clears_a_model_bulging_past_the_surfaces(tmp_path):
    """The mesh inflated by 0.05 past the surfaces fitted to its rulings: every position collides with
    its own patch by about 0.05 (minus the facets' sagitta); lifted along the normal by about that much
    each one clears the model (brute force against every triangle at the tip the CL file cuts), and the
    whole surface is millable. A lift limit below the bulge drops them all."""
    from dataclasses import replace

    V, F = rm.cylinder(k=48, rows=3)
    s = strips_of(V, F, tmp_path)
    bulged = replace(s, V=s.V * [1.05, 1.05, 1.0])
    sag = 1.05 * (1 - np.cos(np.pi / 48)) + 1e-4      # the facets' sagitta; the cubic rails' own error < 1e-4
    for max_lift, cleared in ((0.1, True), (0.02, False)):
        work = tmp_path / f"lift{max_lift}"
        work.mkdir()
        art = milling.run({"strips": bulged}, milling.Config(diagonal_mm=None, tool_radius_mm=0.2, extension_mm=0.05,
                                                             max_lift_mm=max_lift), StageContext(workdir=work))
        m, a = art.metrics, art.arrays
        n = int(m["tool_positions"])
        assert m["collision_positions"] == m["collision_positions_own"] == n
        assert np.all((a["cl_model_penetration_mm"] > 0.05 - sag) & (a["cl_model_penetration_mm"] < 0.05 + 1e-3))
        patch, _, u, ctip, caxis, pen = cut_rows(work / "toolpath.csv")
        if not cleared:
            assert m["dropped_positions"] == n and m["cut_positions"] == 0 and m["millable_share"] == 0
            assert np.all(a["cl_lift_mm"] == 0) and np.all(a["cl_dropped"])
            continue
        assert m["lifted_positions"] == n and m["dropped_positions"] == 0 and m["cut_positions"] == n
        assert m["millable_share"] == pytest.approx(1.0) and m["millable_share_unlifted"] == 0
        lift = a["cl_lift_mm"]
        assert np.all((lift >= 0.05 - sag) & (lift <= 0.05 + 1e-3)) and m["lift_max_mm"] <= max_lift
        # the CL file cuts at tip + lift * normal, the normal pointing away from the cylinder's axis
        assert np.allclose(ctip, a["cl_tip_mm"] + lift[:, None] * a["cl_normal"], atol=1e-8)
        radial = a["cl_normal"][:, :2] * a["cl_tip_mm"][:, :2]
        assert np.all(radial.sum(axis=1) > 0) and np.allclose(np.hypot(ctip[:, 0], ctip[:, 1]) - 1.2, lift, atol=2e-3)
        bf = brute_force_penetration(bulged.V, bulged.F, ctip, caxis, a["cl_length_mm"], 0.2)
        assert bf.max() <= 0.01 and pen.max() <= 0.01 and np.allclose(pen, a["cl_cut_penetration_mm"], atol=1e-6)
        assert sampled_penetration(bulged.V, bulged.F, ctip[::7], caxis[::7], a["cl_length_mm"][::7], 0.2).max() <= 0.01


def test_lift_never_moves_a_cutter_into_another_part(tmp_path):
    """Beside the column, lifting off the cylinder moves the cutter towards the column: the positions
    facing it stay dropped, and every position cut (lifted or not) clears the whole model by brute force."""
    V, F = cylinder_beside_a_column()
    s, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.2, extension_mm=0.05, clearance_mm=1.0,
                        approach_mm=0.3, max_lift_mm=0.2)
    m, a = art.metrics, art.arrays
    cyl = a["cl_patch"] == s.face_fields["patch"][0]
    ang = np.arctan2(a["cl_tip_mm"][cyl, 1], a["cl_tip_mm"][cyl, 0])
    assert np.all(a["cl_dropped"][cyl][np.abs(ang) < 0.2])
    assert np.array_equal(a["cl_dropped"], a["cl_collides"] & (a["cl_lift_mm"] == 0))
    assert m["dropped_positions"] == a["cl_dropped"].sum() and m["lifted_positions"] == (a["cl_lift_mm"] > 0).sum()
    patch, _, u, ctip, caxis, pen = cut_rows(work / "toolpath.csv")
    key = {(int(p), round(float(x), 9)): i for i, (p, x) in enumerate(zip(a["cl_patch"], a["cl_u"]))}
    idx = np.array([key[(int(p), round(float(x), 9))] for p, x in zip(patch, u)])
    assert len(idx) == m["cut_positions"] > 0 and not a["cl_dropped"][idx].any()
    bf = brute_force_penetration(V, F, ctip, caxis, a["cl_length_mm"][idx], 0.2)
    assert bf.max() <= 0.01 and m["cut_penetration_max_mm"] <= 0.01
    # the moves between consecutive cut positions too, as the machine interpolates them (every
    # triangle, 15 interior points)
    consecutive = np.flatnonzero((patch[1:] == patch[:-1]) & (idx[1:] == idx[:-1] + 1))
    s_ = np.linspace(0, 1, 17)[1:-1, None]
    for k in consecutive:
        T = (1 - s_) * ctip[k] + s_ * ctip[k + 1]
        A_ = (1 - s_) * caxis[k] + s_ * caxis[k + 1]
        A_ /= np.linalg.norm(A_, axis=1, keepdims=True)
        Lk = (1 - s_[:, 0]) * a["cl_length_mm"][idx[k]] + s_[:, 0] * a["cl_length_mm"][idx[k + 1]]
        assert brute_force_penetration(V, F, T, A_, Lk, 0.2).max() <= 0.01


def test_surfaces_facing_down_are_reached_without_crossing_the_part(tmp_path):
    """A square column lying on its side (rulings along x): one of its four planar sides faces straight
    down.  Every run is reached along its normal from the clearance sphere, so no move enters the part
    (checked densely against every triangle), where a vertical descent from above onto those sides
    would run through it."""
    V, F = rm.capped_prism(n=4, rows=3)            # a square column: four planar sides, creased
    c, s_ = np.cos(np.pi / 4), np.sin(np.pi / 4)
    V = V[:, [2, 0, 1]] @ np.array([[1, 0, 0], [0, c, -s_], [0, s_, c]]).T    # on its side, one side facing down
    _, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_radius_mm=0.1, extension_mm=0.05, clearance_mm=0.5,
                        approach_mm=0.2)
    m = art.metrics
    _, moves, data = read_csv(work / "toolpath.csv")
    assert m["cut_runs"] == 4 and m["collision_positions"] == 0 and m["link_moves_colliding"] == 0
    assert np.sum(art.arrays["cl_normal"][:, 2] < -0.99) == m["tool_positions"] / 4    # the side facing down
    tip, axis = data[:, 3:6], data[:, 6:9]
    L = art.arrays["cl_length_mm"].max()
    rows = [i for i, w in enumerate(moves) if w != "cut" and i > 0]
    t = np.linspace(0, 1, 41)
    P = np.concatenate([tip[i - 1] + np.outer(t, tip[i] - tip[i - 1]) for i in rows])
    A = np.repeat(axis[rows], len(t), axis=0)
    pen = brute_force_penetration(V, F, P, A, np.full(len(P), L * 0.999), 0.1)
    assert pen.max() <= 0.01
    down = [i for i, w in enumerate(moves) if w == "down" and tip[i, 2] < V[:, 2].min()]   # under the part
    assert len(down) == 1
    for i in down:   # the vertical alternative: straight up from the approach point
        P = tip[i] + np.outer(t, [0.0, 0.0, 3.0])
        assert brute_force_penetration(V, F, P, np.repeat(axis[i:i + 1], len(t), 0), np.full(len(t), L), 0.1).max() > 0.05


def test_first_step_file_of_a_process_has_the_fixed_header(tmp_path):
    """OCC registers the STEP writer's parameters with its first writer: set before that, they are
    ignored, and the first file of a fresh process would carry OCC's own product name and counter."""
    import subprocess
    import sys

    code = ("import sys; from pathlib import Path; import numpy as np\n"
            "from pipeline.fabrication.occ_export import build_shell, export_step\n"
            "from pipeline.fabrication.ruled_surface import fit_ruled_patch\n"
            "t = np.linspace(0, 1, 5)[:, None]\n"
            "p = fit_ruled_patch(np.hstack([t, 0 * t, 0 * t]), np.hstack([t, 0 * t + 1, 0 * t]))\n"
            "export_step(build_shell([p], 1.0, 0.01)[0], Path(sys.argv[1]))\n")
    path = tmp_path / "one.step"
    proc = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = path.read_text()
    assert "PRODUCT('devfab ruled surfaces','devfab ruled surfaces'" in text and "translator" not in text
    assert "AUTOMOTIVE_DESIGN" in text and "'1970-01-01T00:00:00'" in text


def test_a_ruling_spacing_given_for_another_part_size_is_noted(tmp_path):
    """Strips spaced in mm for a part of one size, milled at another: the run says how far apart the
    rulings really are on the milled part and what to change; at the same size it says nothing."""
    V, F = rm.random_cylinder(40, 16)
    s = strips_of(V, F, tmp_path, dihedral_tol_deg=None, trace_spacing_mm=15.0, diagonal_mm=120.0)
    notes = {}
    for size in (120.0, 240.0):
        work = tmp_path / f"m{int(size)}"
        work.mkdir()
        ctx = StageContext(workdir=work)
        milling.run({"strips": s}, milling.Config(diagonal_mm=size, tool_radius_mm=1.0), ctx)
        notes[size] = [n for n in ctx.notes if "trace_spacing_mm" in n]
    assert notes[120.0] == []
    assert len(notes[240.0]) == 1 and "30 mm apart" in notes[240.0][0] and "diagonal_mm" in notes[240.0][0]
