"""cut stage: every component of the cut mesh is a disk, seams lie on its boundary, maps round-trip."""


import numpy as np
import pytest
import trimesh
from pydantic import ValidationError

from pipeline.artifacts import MeshArtifact
from pipeline.engine import StageContext
from pipeline.errors import DegenerateMeshError
from pipeline.geometry.developable.energies import energy, ruling_directions
from pipeline.geometry.core.topology import (boundary_edges, boundary_loops, boundary_vertex_mask, connected_components,
                                    euler_characteristic, unique_edges)
from stages import cut
from tests.meshdata import square_torus

from tests.meshdata import MESHES  # noqa: E402


# --------------------------------------------------------------------------- synthetic shapes


def _grid(nu, nv, closed_u):
    i, j = np.meshgrid(np.arange(nu if closed_u else nu - 1), np.arange(nv - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    idx = lambda a, b: (a % nu) * nv + b  # noqa: E731
    return np.concatenate([np.stack([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], 1),
                           np.stack([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)], 1)]).astype(np.int64)


def open_cylinder(nu=24, nv=8):
    t = 2 * np.pi * np.arange(nu) / nu
    z = np.linspace(0, 2, nv)
    V = np.stack([np.repeat(np.cos(t), nv), np.repeat(np.sin(t), nv), np.tile(z, nu)], 1)
    return V, _grid(nu, nv, True)[:, [0, 2, 1]]


def open_sheet(nu=10, nv=8):
    V = np.stack([np.repeat(np.arange(nu), nv), np.tile(np.arange(nv), nu), np.zeros(nu * nv)], 1).astype(float)
    return V, _grid(nu, nv, False)




def _tm(mesh, subdivisions):
    V, F = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    for _ in range(subdivisions):
        V, F = trimesh.remesh.subdivide(V, F)
    m = trimesh.Trimesh(V, F, process=True)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


SHAPES = {
    "capped_prism": lambda: _tm(trimesh.creation.cylinder(radius=1, height=2, sections=6), 2),
    "box": lambda: _tm(trimesh.creation.box(), 3),
    "cone": lambda: _tm(trimesh.creation.cone(radius=1, height=2, sections=24), 1),
    "closed_cylinder": lambda: _tm(trimesh.creation.cylinder(radius=1, height=2, sections=24), 1),
    "open_cylinder": open_cylinder,
    "square_torus": square_torus,
    "open_sheet": open_sheet,
}


def fields(V, F):
    """The develop stage's fields on a unit-diagonal copy (cov energy, ruling directions)."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    X = (V - (lo + hi) / 2) / np.linalg.norm(hi - lo)
    return energy("cov", X, F)[0], ruling_directions(X, F)


def developed(V, F, e=None, r=None):
    if e is None:
        e, r = fields(V, F)
    return MeshArtifact(V=V, F=F, vertex_fields={"energy": e, "ruling": r})


def run_cut(art, tmp_path, **cfg):
    return cut.run({"develop": art}, cut.Config(**cfg), StageContext(workdir=tmp_path, quiet=True))


# --------------------------------------------------------------------------- the contract


def check_contract(out: MeshArtifact, dev: MeshArtifact):
    V, F = np.asarray(dev.V), np.asarray(dev.F)
    src = out.vertex_fields["source_vertex"]
    assert src.dtype == np.int64 and out.F.shape == F.shape
    # round trip: same faces, same positions (exactly), fields carried over
    assert np.array_equal(src[out.F], F)
    assert np.array_equal(out.V, V[src])
    assert np.array_equal(out.vertex_fields["energy"], dev.vertex_fields["energy"][src])
    assert np.array_equal(out.vertex_fields["ruling"], dev.vertex_fields["ruling"][src])
    assert out.vertex_fields["seam"].dtype == np.uint8
    # every component a disk, numbered 0..k-1 like connected_components
    k, _, fl = connected_components(out.F, len(out.V))
    assert np.array_equal(out.face_fields["component"], fl) and out.face_fields["component"].dtype == np.int64
    assert euler_characteristic(out.F, len(out.V)).tolist() == [1] * k
    starts = [lp[0] for lp in boundary_loops(out.F)]
    assert sorted(fl_v for fl_v in connected_components(out.F, len(out.V))[1][starts]) == list(range(k))
    # seams on the boundary
    bd = boundary_vertex_mask(out.F, len(out.V))
    assert np.all(bd[out.vertex_fields["seam"].astype(bool)])
    # cut edges are real interior edges, sorted rows
    ce = out.arrays["cut_edges"]
    assert ce.dtype == np.int64 and ce.ndim == 2 and ce.shape[1] == 2
    E, _ = unique_edges(F)
    keys = E[:, 0] * len(V) + E[:, 1]
    ck = ce[:, 0] * len(V) + ce[:, 1]
    assert np.all(ce[:, 0] < ce[:, 1]) and np.all(np.diff(ck) > 0) and np.all(np.isin(ck, keys))
    orig_b = boundary_edges(F)
    ob = set(map(tuple, np.sort(orig_b, axis=1).tolist()))
    assert not (set(map(tuple, ce.tolist())) & ob)
    # pairing rule of the flatten stage: cut-mesh boundary edges not on the original boundary come in
    # pairs with equal source pairs, exactly the cut edges
    B = np.sort(src[boundary_edges(out.F)], axis=1)
    B = B[[tuple(b) not in ob for b in B.tolist()]]
    u, cnt = np.unique(B, axis=0, return_counts=True)
    assert np.all(cnt == 2)
    assert np.array_equal(u.reshape(-1, 2), ce.reshape(-1, 2))
    return k


@pytest.mark.parametrize("name", list(SHAPES))
def test_synthetic_shapes_cut_to_disks(tmp_path, name):
    V, F = SHAPES[name]()
    dev = developed(V, F)
    out = run_cut(dev, tmp_path)
    check_contract(out, dev)
    m = out.metrics
    assert m["components"] == 1
    if name in ("open_sheet",):
        assert m["cut_edges"] == 0 and np.array_equal(out.F, F) and np.array_equal(out.V, V)
    if name == "open_cylinder":  # no seams: one path joining the two rims
        assert m["seam_vertices"] == 0 and m["cut_edges"] > 0
        assert np.isclose(m["cut_length_over_diag"] * np.linalg.norm(V.max(0) - V.min(0)), 2.0)
    if name == "box":  # the 8 corners joined along 7 box edges (each split in 8 by the subdivision)
        assert m["seam_vertices"] == 8 and m["cut_edges"] == 56
    if name == "square_torus":
        assert m["genus_total"] == 1 and m["loop_edges"] > 0
    if name in ("capped_prism", "cone", "closed_cylinder", "box", "square_torus"):
        assert m["seam_vertices"] >= 2 and m["extra_terminals"] == 0


def test_seam_vertices_follow_the_curvature(tmp_path):
    V, F = SHAPES["box"]()
    e, r = fields(V, F)
    out = run_cut(developed(V, F, e, r), tmp_path)
    seams = np.unique(out.vertex_fields["source_vertex"][out.vertex_fields["seam"].astype(bool)])
    corners = np.flatnonzero(np.all(np.isclose(np.abs(V), 0.5), axis=1))
    assert np.array_equal(seams, corners)


def test_angle_defect_measure_ignores_bent_but_flat_vertices(tmp_path):
    """measure: angle_defect thresholds |K|, not the energy field: with an energy that calls every vertex
    of a box non-developable (what a slightly bent but intrinsically flat star looks like after the
    develop stage's snap), measure: energy cuts through all of them, measure: angle_defect exactly
    through the 8 corners (K = π/2 each; the edge and face vertices have K = 0) with a shorter cut."""
    V, F = SHAPES["box"]()
    _, r = fields(V, F)
    dev = developed(V, F, np.ones(len(V)), r)
    by_energy = run_cut(dev, tmp_path, epsilon=0.5, drop_lowest_fraction=0)
    by_k = run_cut(dev, tmp_path, epsilon=1e-3, drop_lowest_fraction=0, measure="angle_defect")
    check_contract(by_k, dev)
    corners = np.flatnonzero(np.all(np.isclose(np.abs(V), 0.5), axis=1))
    seams = np.unique(by_k.vertex_fields["source_vertex"][by_k.vertex_fields["seam"].astype(bool)])
    assert np.array_equal(seams, corners)
    assert by_energy.metrics["seam_vertices"] == len(V) and by_k.metrics["seam_vertices"] == 8
    assert by_k.metrics["cut_length_over_diag"] < by_energy.metrics["cut_length_over_diag"]


def test_several_components(tmp_path):
    parts = [SHAPES["cone"](), open_cylinder(), square_torus(16, 2), open_sheet(), SHAPES["box"]()]
    Vs, Fs, off = [], [], 0
    for k, (V, F) in enumerate(parts):
        Vs.append(V + [5.0 * k, 0, 0])
        Fs.append(F + off)
        off += len(V)
    V, F = np.concatenate(Vs), np.concatenate(Fs)
    dev = developed(V, F)
    out = run_cut(dev, tmp_path)
    assert check_contract(out, dev) == 5
    assert out.metrics["components"] == 5 and out.metrics["genus_total"] == 1
    # the sheet (4th part) is untouched
    comp = out.face_fields["component"]
    sheet_faces = np.arange(sum(len(p[1]) for p in parts[:3]), sum(len(p[1]) for p in parts[:4]))
    assert len(np.unique(comp[sheet_faces])) == 1
    sv = np.unique(out.F[sheet_faces])
    assert len(sv) == len(parts[3][0])


def test_no_vertex_above_epsilon(tmp_path):
    # closed sphere with a flat energy field: a minimal cut between two far-apart vertices
    ico = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(ico.vertices), np.asarray(ico.faces, dtype=np.int64)
    dev = developed(V, F, np.zeros(len(V)), np.zeros((len(V), 3)))
    out = run_cut(dev, tmp_path, epsilon=0.5)
    check_contract(out, dev)
    m = out.metrics
    assert m["seam_vertices"] == 0 and m["extra_terminals"] == 2 and m["cut_edges"] >= 1
    ends = out.info["extra_terminals"]
    assert np.linalg.norm(V[ends[0]] - V[ends[1]]) > 1.0  # far apart on the unit sphere
    assert out.vertex_fields["seam"].sum() >= 2  # the two added terminals are cut terminals
    # a torus with no seam: loops alone make it a disk
    V, F = square_torus(16, 2)
    dev = developed(V, F, np.zeros(len(V)), np.zeros((len(V), 3)))
    out = run_cut(dev, tmp_path, epsilon=1.0)
    check_contract(out, dev)
    assert out.metrics["seam_vertices"] == 0 and out.metrics["genus_total"] == 1 and len(out.info["loop_roots"]) == 1
    # a huge epsilon on the box: no seams, a minimal cut, still a disk
    V, F = SHAPES["box"]()
    dev = developed(V, F)
    out = run_cut(dev, tmp_path, epsilon=1e9)
    check_contract(out, dev)
    assert out.metrics["seam_vertices"] == 0 and out.metrics["extra_terminals"] == 2
    # with one seam vertex, the minimal cut starts there
    e = np.zeros(len(V))
    e[0 if not boundary_vertex_mask(F, len(V))[0] else 1] = 1.0
    out = run_cut(developed(V, F, e, np.zeros((len(V), 3))), tmp_path, epsilon=0.5)
    check_contract(out, dev.__class__(V=V, F=F, vertex_fields={"energy": e, "ruling": np.zeros((len(V), 3))}))
    assert out.metrics["seam_vertices"] == 1 and out.metrics["extra_terminals"] == 1


def test_config_options(tmp_path):
    V, F = SHAPES["closed_cylinder"]()
    e, r = fields(V, F)
    rng = np.random.default_rng(0)
    e_noisy = e + 1e-3 * rng.random(len(V))
    dev = developed(V, F, e_noisy, r)
    raw = run_cut(dev, tmp_path, epsilon=1e-3, drop_lowest_fraction=0.0)
    smoothed = run_cut(dev, tmp_path, epsilon=1e-3, drop_lowest_fraction=0.0,
                       smooth_energy={"energy": "laplacian", "alpha": 1.0})
    hess = run_cut(dev, tmp_path, epsilon=1e-3, smooth_energy={"energy": "curved_hessian", "alpha": 1.0})
    dropped = run_cut(dev, tmp_path, epsilon=0.0, drop_lowest_fraction=0.5)
    for out in (raw, smoothed, hess, dropped):
        check_contract(out, dev)
    assert dropped.metrics["threshold"] > 0 and dropped.metrics["seam_vertices"] <= 0.5 * len(V) + 1
    # smoothing turns isolated speckle into nothing: a flat sheet with 5 % random energy spikes
    V, F = open_sheet(20, 20)
    spikes = np.zeros(len(V))
    spikes[rng.choice(len(V), len(V) // 20, replace=False)] = 2e-3
    dev = developed(V, F, spikes, np.zeros((len(V), 3)))
    raw = run_cut(dev, tmp_path, epsilon=1e-3)
    smoothed = run_cut(dev, tmp_path, epsilon=1e-3, smooth_energy={"energy": "laplacian", "alpha": 1.0})
    check_contract(smoothed, dev)
    assert raw.metrics["seam_vertices"] > 5 and smoothed.metrics["seam_vertices"] == 0
    assert smoothed.metrics["cut_edges"] == 0
    # the metric: b = 0 is plain length, misalignment weight changes the cost only
    plain = run_cut(dev, tmp_path, a=1.0, b=0.0)
    check_contract(plain, dev)
    with pytest.raises(ValidationError):
        cut.Config(a=0.0, b=0.0)
    with pytest.raises(ValidationError):
        cut.Config(epsilon=1e-3, typo=1)
    with pytest.raises(ValidationError):
        cut.Config(smooth_energy={"energy": "biharmonic", "alpha": 1.0})


def test_rejects_nonmanifold_and_nonoriented(tmp_path):
    V, F = open_sheet(4, 4)
    F_bad = np.concatenate([F, F[:1]])
    with pytest.raises(DegenerateMeshError):
        run_cut(developed(V, F_bad, np.zeros(len(V)), np.zeros((len(V), 3))), tmp_path)
    F_flip = F.copy()
    F_flip[0] = F_flip[0, [0, 2, 1]]
    with pytest.raises(DegenerateMeshError):
        run_cut(developed(V, F_flip, np.zeros(len(V)), np.zeros((len(V), 3))), tmp_path)


def test_deterministic_and_preview(tmp_path):
    V, F = square_torus(24, 3)
    dev = developed(V, F)
    a = run_cut(dev, tmp_path)
    b = run_cut(dev, tmp_path)
    assert a.equals(b)
    png = tmp_path / "cut.png"
    cut.preview(a, png)
    assert png.stat().st_size > 1000
    a.save(tmp_path / "art")
    assert MeshArtifact.load(tmp_path / "art").equals(a)


@pytest.fixture(scope="module")
def coarse_bunny():
    from pipeline.geometry.remeshing.coarsen import coarsen_mesh
    from tests.meshdata import read_obj_geometry

    V, F = read_obj_geometry(MESHES / "bunny.obj")
    Vc, Fc, _ = coarsen_mesh(V, F, target_faces=2000, iterations=3)
    return Vc, Fc


@pytest.mark.parametrize("epsilon", [1e-2, 1e9])
def test_bunny_holes_end_on_the_disk_boundary(tmp_path, coarse_bunny, epsilon):
    V, F = coarse_bunny
    loops = boundary_loops(F)
    assert len(loops) == 5
    dev = developed(V, F)
    out = run_cut(dev, tmp_path, epsilon=epsilon)
    assert check_contract(out, dev) == 1
    # one boundary loop holding every vertex of the five holes
    cut_loops = boundary_loops(out.F)
    assert len(cut_loops) == 1
    on_loop = np.unique(out.vertex_fields["source_vertex"][cut_loops[0]])
    for lp in loops:
        assert np.all(np.isin(lp, on_loop))
    if epsilon > 1:  # no seams: only the four bridges between the holes
        assert out.metrics["seam_vertices"] == 0 and out.metrics["cut_edges"] > 0
        assert out.metrics["cut_length_over_diag"] < 2.0
