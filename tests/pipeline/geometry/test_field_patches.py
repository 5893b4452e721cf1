"""Level-set rulings of developable regions (pipeline.geometry.rulings.field_patches, strips ``method: field``)."""

import numpy as np
import pytest

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.geometry.core.quantities import face_areas
from pipeline.geometry.rulings.edge_strips import default_dihedral_tol
from pipeline.geometry.rulings.field_patches import FieldSettings, field_patches, shape_operator_rulings, tree_signs
from stages import strips
from tests import ruled_meshes as rm

APEX = np.array([0.0, 0.0, 3.0])


def _run(V, F, **kw):
    return field_patches(V, F, np.ones(len(F), bool), FieldSettings(**kw), default_dihedral_tol(V, F))[0]


def _cover(V, F, res):
    A = face_areas(V, F)
    return A[res.face_patch >= 0].sum() / A.sum()


def _cone_angles(patches, apex):
    """Angle (degrees) between each ruling and the line from its end A to the cone's apex."""
    out = []
    for p in patches:
        u = p.B - p.A
        w = apex - p.A
        c = np.abs(np.einsum("ij,ij->i", u, w)) / (np.linalg.norm(u, axis=1) * np.linalg.norm(w, axis=1))
        out.append(np.degrees(np.arccos(np.clip(c, 0, 1))))
    return np.concatenate(out)


def _segments_cross(a0, a1, b0, b1, tol):
    """Whether the 3-D segments a0a1 and b0b1 come closer than ``tol`` away from their ends (sampled)."""
    s = np.linspace(0.02, 0.98, 60)
    P = a0 + s[:, None] * (a1 - a0)
    Q = b0 + s[:, None] * (b1 - b0)
    return np.linalg.norm(P[:, None] - Q[None], axis=2).min() < tol


@pytest.mark.parametrize("seed", range(8))
def test_irregular_cone_rulings_run_through_the_apex(seed):
    """An irregularly triangulated cone sector (rulings cross the mesh edges): one patch covers most of
    it (measured 0.925-0.988 over seeds 0-7: faces beyond the outermost rulings by more than half a
    spacing stay uncovered) and the rulings point at the apex (median within 0.5°, every one within 1.2°:
    the turn towards planar strips moves them by up to a degree)."""
    V, F = rm.random_cone(40, 16, seed=seed)
    res = _run(V, F)
    assert len(res.patches) == 1
    assert _cover(V, F, res) >= 0.9
    ang = _cone_angles(res.patches, APEX)
    assert len(ang) >= 12 and np.median(ang) < 0.5 and ang.max() < 1.2


def test_irregular_cylinder_rulings_are_generators():
    V, F = rm.random_cylinder(80, 32)
    res = _run(V, F)
    assert len(res.patches) == 1 and _cover(V, F, res) >= 0.95
    p = res.patches[0]
    u = (p.B - p.A) / np.linalg.norm(p.B - p.A, axis=1)[:, None]
    assert np.degrees(np.arccos(np.abs(u[:, 2]))).max() < 0.5
    # the ends lie on the cylinder, near its top and bottom rims
    r = np.linalg.norm(np.vstack([p.A, p.B])[:, :2], axis=1)
    assert np.abs(r - 1).max() < 3e-3


def test_rulings_never_cross_within_a_patch():
    V, F = rm.random_cone(40, 16, seed=2)
    res = _run(V, F)
    h = np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean()
    for p in res.patches:
        k = len(p.A)
        for i in range(k):
            for j in range(i + 1, k):
                assert not _segments_cross(p.A[i], p.B[i], p.A[j], p.B[j], 1e-3 * h), (i, j)


def test_rigid_motion_invariance():
    """Rotating and moving the mesh moves the rulings with it: the same faces covered and the same
    rulings (as unordered segments: the sign of the ruling field, hence which end is A and the order
    of the rulings, comes from an eigenvector's arbitrary sign)."""
    V, F = rm.random_cone(40, 16, seed=3)
    rng = np.random.default_rng(7)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    shift = np.array([0.3, -1.2, 2.0])
    a = _run(V, F)
    b = _run(V @ Q.T + shift, F)
    assert len(a.patches) == len(b.patches)
    assert np.array_equal(a.face_patch >= 0, b.face_patch >= 0)
    seg_a = np.concatenate([np.stack([p.A, p.B], 1) for p in a.patches]) @ Q.T + shift
    seg_b = np.concatenate([np.stack([p.A, p.B], 1) for p in b.patches])
    assert len(seg_a) == len(seg_b)
    d = np.minimum(np.abs(seg_a[:, None] - seg_b[None]).max(axis=(2, 3)),
                   np.abs(seg_a[:, None, ::-1] - seg_b[None]).max(axis=(2, 3)))
    assert d.min(axis=1).max() < 1e-6


def test_shape_operator_ruling_of_a_cylinder_is_its_axis():
    """On a cylinder triangulated along its generators (vertex normals exact) the zero-curvature direction
    is the axis and the other principal curvature 1/radius (up to the chord's sagitta); on an irregular
    triangulation (vertex normals only first-order accurate) the smoothed estimate still follows the axis
    (median within 6° after four rounds)."""
    V, F = rm.cylinder(k=48, rows=4, radius=2.0)
    d, bend = shape_operator_rulings(V, F, 0)
    assert np.degrees(np.arccos(np.abs(d[:, 2]))).max() < 1e-6
    assert np.allclose(bend, 0.5, rtol=0.01)
    V, F = rm.random_cylinder(60, 20, radius=2.0)
    d, bend = shape_operator_rulings(V, F, 4)
    assert np.median(np.degrees(np.arccos(np.abs(d[:, 2])))) < 6.0
    assert np.median(bend) == pytest.approx(0.5, rel=0.05)


def test_tree_signs_orient_a_line_field_path():
    """Signs along a path whose pair signs alternate: every product x_f x_g matches the pair sign."""
    n = 9
    pairs = np.stack([np.arange(n - 1), np.arange(1, n)], 1)
    agree = np.array([True, False, False, True, False, True, True, False])
    x = tree_signs(n, pairs, agree, np.ones(n - 1))
    assert np.array_equal(x[pairs[:, 0]] * x[pairs[:, 1]] > 0, agree)


def test_strips_stage_field_method(tmp_path):
    """``method: field`` in the strips stage: its patches are in the artifact like traced ones (CSR
    rulings, face fields consistent), and it covers the irregular cylinder."""
    V, F = rm.random_cylinder(80, 32)
    art = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(method="field"), StageContext(workdir=tmp_path))
    m, a = art.metrics, art.arrays
    assert m["strip_area_share"] > 0.95 and m["patches"] == 1
    pp = a["patch_ptr"]
    assert pp[-1] == len(a["patch_rulings"]) and bool(a["patch_traced"][0])
    patch, strip = art.face_fields["patch"], art.face_fields["strip"]
    assert np.array_equal(patch >= 0, strip >= 0)
    assert strip.max() < pp[1] - 1
    assert m["planarity_error_over_diag"] < 1e-3


def test_field_patch_mills_as_one_ruled_face(tmp_path):
    """The irregular half cylinder through strips (``method: field``) and milling: one ruled B-spline
    face in one valid shell covering > 90 % of the mesh, twisting < 0.5° (read back from STEP), lying
    on the true cylinder to within 2.5 times the mesh's own chordal error."""
    from pipeline.fabrication.ruled_surface import surfaces_from_arrays
    from stages import milling

    V, F = rm.random_cylinder(80, 32)
    s = strips.run({"develop": MeshArtifact(V=V, F=F)}, strips.Config(method="field"), StageContext(workdir=tmp_path))
    work = tmp_path / "files"
    work.mkdir()
    art = milling.run({"strips": s}, milling.Config(), StageContext(workdir=work))
    m = art.metrics
    assert m["step_valid"] == 1 and m["step_faces"] == 1 and m["step_shells"] == 1
    assert m["step_area_share"] > 0.9 and m["step_twist_max_deg"] < 0.5
    scale = m["mm_per_unit"]
    sag = np.abs(np.linalg.norm(V[F].mean(axis=1)[:, :2], axis=1) - 1).max()
    for surf in surfaces_from_arrays(art.arrays):
        P = surf.evaluate(np.linspace(0, 1, 50)[:, None], np.linspace(0, 1, 5)[None, :]).reshape(-1, 3) / scale
        assert np.abs(np.linalg.norm(P[:, :2], axis=1) - 1).max() < 2.5 * sag
    strips.preview(s, tmp_path / "field.png")
    assert (tmp_path / "field.png").stat().st_size > 1000


def test_field_method_keeps_edge_patches_of_exact_discrete_developables(tmp_path):
    """On ruling-aligned exact meshes ``method: field`` keeps ``auto``'s edge patches (the same rulings
    first, the same patch on every face they cover); on the cylinder and the tangent developable
    nothing is left for the field (the few faces left cross no level there), on
    the folded sheet the two end panels (planar, bounded by one fold: planar polygons for ``auto``
    without its planar patches)
    become field patches of their own, planar to rounding."""
    for name, V, F in (("cylinder", *rm.cylinder(k=32, rows=4)), ("tangent", *rm.tangent_developable(k=800, rows=12)),
                       ("folded", *rm.folded_sheet())):
        art = {m: strips.run({"develop": MeshArtifact(V=V, F=F)},
                             strips.Config(method=m, dihedral_tol_deg=1e-3, planar_patches=False),
                             StageContext(workdir=tmp_path)) for m in ("auto", "field")}
        a, f = art["auto"], art["field"]
        ke = len(a.arrays["ruling_ends"])
        assert np.array_equal(f.arrays["ruling_ends"][:ke], a.arrays["ruling_ends"])
        mine = a.face_fields["patch"] >= 0
        assert np.array_equal(f.face_fields["patch"][mine], a.face_fields["patch"][mine])
        if name in ("cylinder", "tangent"):
            assert f.metrics["patches"] == a.metrics["patches"] and f.metrics["traced_patches"] == 0
            assert f.metrics["strip_area_share"] == pytest.approx(a.metrics["strip_area_share"])
        else:
            assert a.metrics["strip_area_share"] == pytest.approx(0.5)
            assert f.metrics["strip_area_share"] > 0.9 and f.metrics["traced_patches"] == 2
            assert f.metrics["planarity_error_max"] < 1e-9


def test_field_patches_of_the_developed_bundled_example(tmp_path, bundled_run):
    """On the developed spot every field patch is a run of non-crossing rulings whose strips twist at
    most ``max_strip_twist_deg`` and stay on the mesh, each ruling within the straightness tolerance of
    the level set it came from; the faces it covers lie on its strips."""
    from pathlib import Path

    from pipeline.artifacts import load_artifact
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.rulings.traced_strips import strip_normal_angle

    dev = load_artifact(Path(bundled_run) / "develop" / "artifact")
    V, F = np.asarray(dev.V), np.asarray(dev.F)
    res = _run(V, F)
    h = np.linalg.norm(V[F[:, 1]] - V[F[:, 0]], axis=1).mean()
    assert len(res.patches) >= 5 and _cover(V, F, res) > 0.05
    md = MeshDistance(V, F)
    for p in res.patches:
        assert np.all(strip_normal_angle(p.A, p.B)[:-1] <= np.radians(2.0) + 1e-12)
        L = np.linalg.norm(p.B - p.A, axis=1)
        assert np.all(L >= 2 * h * (1 - 1e-9)) and np.all(p.straightness <= 0.03 * L + 1e-12)
        assert md.query(np.vstack([p.A, p.B]))[1].max() < 0.25 * h
        for i in range(len(p.A) - 1):
            assert not _segments_cross(p.A[i], p.B[i], p.A[i + 1], p.B[i + 1], 1e-3 * h)



def test_a_ruling_crossing_its_neighbour_is_dropped_instead_of_splitting_the_run():
    """Eleven parallel rulings across the unit square, the top end of the sixth (index 5) pushed past
    the seventh's and the eighth's (its strip to the seventh folds over, as where a fan's level sets
    crowd): the run is not split there; dropping the seventh would leave the sixth crossing the eighth,
    so the sixth is dropped and the strip from the fifth to the seventh, which is planar, carries on.
    Exact rulings give one run of all."""
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.rulings.field_patches import planar_strip_runs
    from pipeline.geometry.rulings.patches import field_settings_of
    from stages import strips

    u, v = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21), indexing="ij")
    V = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)
    i = np.arange(20)[:, None] * 21 + np.arange(20)[None, :]
    F = np.concatenate([np.stack([i, i + 21, i + 22], -1).reshape(-1, 3), np.stack([i, i + 22, i + 1], -1).reshape(-1, 3)])
    x = np.linspace(0.25, 0.75, 11)
    A = np.stack([x, 0.05 + 0 * x, 0 * x], 1)
    B = np.stack([x, 0.95 + 0 * x, 0 * x], 1)
    settings = field_settings_of(strips.Config())
    md = MeshDistance(V, F)
    up = np.tile([0.0, 0.0, 1.0], (11, 1))
    stats = {"strips_twisted": 0, "strips_off_surface": 0}
    _, _, runs = planar_strip_runs(A, B, up, settings, md, 0.01, stats)
    assert [r.tolist() for r in runs] == [list(range(11))] and stats.get("rulings_dropped_to_link", 0) == 0
    B[5, 0] = x[7] + 0.02
    stats = {"strips_twisted": 0, "strips_off_surface": 0}
    _, _, runs = planar_strip_runs(A, B, up, settings, md, 0.01, stats)
    assert stats["strips_twisted"] >= 1 and stats["rulings_dropped_to_link"] == 1
    assert [r.tolist() for r in runs] == [[0, 1, 2, 3, 4, 6, 7, 8, 9, 10]]

def test_end_rulings_extend_a_run_by_one_step_but_never_past_the_mesh():
    """On the unit square, runs of parallel rulings (x = 0.3, 0.4, 0.5 and x = 0.85, 0.95, y from 0 to
    1) get one ruling more at each end: a whole step out where that lies on the mesh (x = 0.2, 0.6,
    0.75), but at x = 0.95 the step would leave the square, so the largest fraction that stays on it
    (a half: x = 1.0) is taken; the levels are extrapolated alike, and the new rulings stay parallel
    (not snapped)."""
    from pipeline.geometry.core.distance import MeshDistance
    from pipeline.geometry.rulings.traced_strips import extrapolated_end_rulings

    u, v = np.meshgrid(np.linspace(0, 1, 21), np.linspace(0, 1, 21), indexing="ij")
    V = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)
    i = np.arange(20)[:, None] * 21 + np.arange(20)[None, :]
    F = np.concatenate([np.stack([i, i + 21, i + 22], -1).reshape(-1, 3), np.stack([i, i + 22, i + 1], -1).reshape(-1, 3)])

    def run(xs):
        xs = np.asarray(xs, float)
        return np.stack([xs, 0 * xs, 0 * xs], 1), np.stack([xs, 1 + 0 * xs, 0 * xs], 1), 10 * xs

    out = extrapolated_end_rulings([run([0.3, 0.4, 0.5]), run([0.85, 0.95])], MeshDistance(V, F), np.radians(2.0),
                                   0.05, 0.5, snap=False)
    (a0, b0, v0), (a1, b1, v1) = out
    assert np.allclose(a0[:, 0], [0.2, 0.3, 0.4, 0.5, 0.6]) and np.allclose(v0, 10 * a0[:, 0])
    assert np.allclose(a1[:, 0], [0.75, 0.85, 0.95, 1.0]) and np.allclose(v1, 10 * a1[:, 0])
    assert np.allclose(b0 - a0, [0, 1, 0]) and np.allclose(b1 - a1, [0, 1, 0])
    # a run already on the square's edges gets nothing
    (a2, _, _), = extrapolated_end_rulings([run([0.0, 0.5, 1.0])], MeshDistance(V, F), np.radians(2.0), 0.05, 0.5,
                                          snap=False)
    assert np.allclose(a2[:, 0], [0.0, 0.5, 1.0])
    # only the ends allowed (the outer ends of runs split from one chain) are extended
    (a3, _, v3), (a4, _, _) = extrapolated_end_rulings([run([0.3, 0.4, 0.5]), run([0.6, 0.7])], MeshDistance(V, F),
                                                       np.radians(2.0), 0.05, 0.5, snap=False,
                                                       ends=np.array([[True, False], [False, True]]))
    assert np.allclose(a3[:, 0], [0.2, 0.3, 0.4, 0.5]) and np.allclose(v3, 10 * a3[:, 0])
    assert np.allclose(a4[:, 0], [0.6, 0.7, 0.8])


def test_large_patches_only_keeps_large_patches_mostly_off_the_planar_regions():
    """Of three field patches on a strip of unit right triangles (area 0.5 each), the one below the area
    limit and the one lying mostly in planar faces are dropped; the kept one is renumbered 0, its faces
    keep their strips and every other face is uncovered."""
    from pipeline.geometry.rulings.patches import large_patches_only
    from pipeline.geometry.rulings.traced_strips import TracedPatch, TracedStrips

    n = 12
    V = np.array([[i, j, 0.0] for i in range(n + 1) for j in (0, 1)])
    F = np.array([[2 * i, 2 * i + 2, 2 * i + 1] for i in range(n)] + [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(n)])
    face_patch = np.array([0] * 2 + [1] * 10 + [2] * 8 + [-1] * 4)           # 1, 5 and 4 area
    face_strip = np.where(face_patch >= 0, np.arange(len(F)) % 3, -1)
    planar = np.zeros(len(F), bool)
    planar[12:18] = True                                                       # 3 of patch 2's 4
    p = TracedPatch(A=np.zeros((2, 3)), B=np.ones((2, 3)), polylines=[], straightness=np.zeros(2))
    res = TracedStrips(patches=[p, p, p], face_patch=face_patch, face_strip=face_strip, spines=[], stats={"patches": 3})
    out = large_patches_only(res, V, F, 2.0, planar)
    assert len(out.patches) == 1 and out.stats["patches"] == 1 and out.stats["field_patches_dropped"] == 2
    assert np.array_equal(out.face_patch, np.where(face_patch == 1, 0, -1))
    assert np.array_equal(out.face_strip[face_patch == 1], face_strip[face_patch == 1])
    assert np.all(out.face_strip[face_patch != 1] == -1)
    assert len(large_patches_only(res, V, F, 2.0).patches) == 2            # without planar faces: both large ones
