"""milling stage: ruled B-spline surfaces, STEP/IGES round trip, flank toolpath, gouge and twist reports."""

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.interpolate import BSpline, make_interp_spline

from pipeline.artifacts import MeshArtifact, load_artifact
from pipeline.engine import StageContext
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
    rows = [l for l in path.read_text().splitlines() if not l.startswith("#")]
    head = rows[0].split(",")
    data = np.array([[float(x) for x in r.split(",")] for r in rows[1:]])
    return head, data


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
    head, data = read_csv(work / "toolpath.csv")
    assert head == ["patch", "ruling", "u", "x", "y", "z", "i", "j", "k", "local_gouge", "global_gouge"]
    assert "UNVERIFIED" in (work / "toolpath.csv").read_text().splitlines()[0]
    assert len(data) == art.metrics["tool_positions"]
    tip, axis = data[:, 3:6], data[:, 6:9]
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
    apt = (work / "toolpath.apt").read_text().splitlines()
    assert "MULTAX/ON" in apt and "UNITS/MM" in apt and apt[-1] == "FINI"
    gotos = [l for l in apt if l.startswith("GOTO/")]
    assert len(gotos) == len(data)
    assert np.allclose([float(x) for x in gotos[0][5:].split(",")], data[0, 3:9], atol=1e-6)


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
    """A non-developable ruled band (hyperboloid): found as strips at a coarse tolerance, then milled
    with its twist and overcut reported rather than hidden."""
    V, F = rm.twisted_strip(k=48, rows=4, phi=0.3)
    s, art, _ = mill(V, F, tmp_path, strips_cfg={"dihedral_tol_deg": 8.0})
    m = art.metrics
    assert s.metrics["rulings"] == 48 and m["surfaces"] == 1
    assert m["twist_max_deg"] > 5.0 and m["patches_twist_over_1deg"] == 1
    assert m["overcut_max_mm"] > 1e-3
    assert np.all(art.arrays["cl_twist_deg"] > 1.0) and np.all(art.arrays["cl_overcut_mm"] > 0)


def test_gouge_checks(tmp_path):
    """Local: cutting the inside of a radius-1 cylinder with a radius-3 tool gouges at every position
    (concave radius 1 < 3), a radius-0.5 tool does not.  Global: a radius-3 tool inside a hexagonal
    prism (planar sides, no local gouge) runs into the other sides and the caps."""
    V, F = rm.cylinder(k=40, rows=3)
    _, art, work = mill(V, F, tmp_path, diagonal_mm=None, tool_side="opposite", tool_radius_mm=3.0)
    n = art.metrics["tool_positions"]
    assert art.metrics["local_gouge_positions"] == n
    _, data = read_csv(work / "toolpath.csv")
    assert np.all(data[:, 9] == 1)
    _, art, _ = mill(V, F, tmp_path / "small", diagonal_mm=None, tool_side="opposite", tool_radius_mm=0.5)
    assert art.metrics["local_gouge_positions"] == 0 and art.metrics["global_gouge_positions"] == 0
    V, F = rm.capped_prism(n=6, rows=3)
    _, art, work = mill(V, F, tmp_path / "prism", diagonal_mm=None, tool_side="opposite", tool_radius_mm=3.0)
    n = art.metrics["tool_positions"]
    assert art.metrics["local_gouge_positions"] == 0 and art.metrics["global_gouge_positions"] == n
    _, data = read_csv(work / "toolpath.csv")
    assert np.all(data[:, 10] == 1)
    _, art, _ = mill(V, F, tmp_path / "prism_out", diagonal_mm=None, tool_radius_mm=3.0, extension_mm=0.1)
    assert art.metrics["global_gouge_positions"] == 0  # from outside a convex prism nothing is in the way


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
    assert read_step_report(step)["faces"] == m["surfaces"]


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
