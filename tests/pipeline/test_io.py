"""Reading, cleaning, validating and writing meshes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from pipeline.errors import MeshInputError
from pipeline.geometry.core import topology as M
from pipeline.geometry.core import quantities as Q
from pipeline.geometry.core.report import mesh_report
from pipeline.io import LoadedMesh, clean_mesh, read_mesh, read_raw, write_mesh
from tests.meshdata import MESHES, icosahedron


def write_obj(path, V, F, extra=""):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in np.asarray(V, float).tolist()]
    lines += ["f " + " ".join(str(i + 1) for i in f) for f in np.asarray(F).tolist()]
    Path(path).write_text(extra + "\n".join(lines) + "\n")
    return Path(path)


def mobius(n=12):
    t = 2 * np.pi * np.arange(n) / n
    c = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    w = np.cos(t / 2)[:, None] * c + np.sin(t / 2)[:, None] * np.array([0, 0, 1.0])
    V = np.concatenate([c + 0.3 * w, c - 0.3 * w])
    F = []
    for k in range(n):
        a, b = k, n + k
        c2, d = (k + 1, n + k + 1) if k < n - 1 else (n, 0)
        F += [[a, b, c2], [b, d, c2]]
    return V, np.asarray(F)


def one_sentence(err: MeshInputError, name: str):
    msg = str(err)
    assert "\n" not in msg and msg.endswith(".")
    assert name in msg
    body = msg.replace(name, "FILE")
    assert body.count(". ") == 0, msg  # one sentence
    assert ";" in msg  # problem; fix
    assert err.exit_code == 3


# ----------------------------------------------------------------------------- real meshes


def test_spot_loads_geometry_only():
    V, F, rep = read_mesh(MESHES / "spot.obj")
    assert V.shape == (2930, 3) and F.shape == (5856, 3)
    assert V.dtype == np.float64 and F.dtype == np.int64
    assert rep["vertices_welded"] == 0 and rep["faces_flipped"] == 0
    r = mesh_report(V, F)
    assert r["closed"] and r["per_component"][0]["genus"] == 0 and r["components"] == 1
    assert not V.flags.writeable


def test_bunny_and_mountain_topology():
    lm = read_mesh(MESHES / "bunny.obj")
    assert isinstance(lm, LoadedMesh)
    assert lm.V.shape == (34834, 3) and lm.F.shape == (69451, 3)
    assert lm.report["unreferenced_vertices_dropped"] == 35947 - 34834
    r = mesh_report(lm.V, lm.F)
    assert r["per_component"][0]["genus"] == 0
    assert r["boundary_loops"] == 5 and r["boundary_loop_lengths"] == [80, 42, 40, 39, 22]
    assert lm.mesh.genus.tolist() == [0]
    V, F, _ = read_mesh(MESHES / "mountain.obj")
    r = mesh_report(V, F)
    assert r["boundary_loops"] == 1 and r["per_component"][0]["euler_characteristic"] == 1
    json.dumps(r)  # plain JSON types


@pytest.mark.parametrize("ext", ["stl", "ply", "off"])
def test_other_formats_load_same_mesh(tmp_path, ext):
    V, F, _ = read_mesh(MESHES / "spot.obj")
    p = tmp_path / f"spot.{ext}"
    trimesh.Trimesh(V, F, process=False).export(p)
    V2, F2, rep = read_mesh(p)
    assert len(V2) == 2930 and len(F2) == 5856
    if ext == "stl":
        assert rep["vertices_welded"] == 3 * 5856 - 2930
    r = mesh_report(V2, F2)
    assert r["closed"] and r["per_component"][0]["genus"] == 0
    np.testing.assert_allclose(Q.face_areas(V2, F2).sum(), Q.face_areas(V, F).sum(),
                               rtol=1e-6)


# ----------------------------------------------------------------------------- cleaning


def test_obj_parser_uvs_normals_negative_indices_quads(tmp_path):
    p = tmp_path / "quad.obj"
    p.write_text(
        "# a unit square as one quad with uv and normals, plus a relative-index triangle\n"
        "mtllib x.mtl\no sq\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvn 0 0 1\n"
        "usemtl m\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"
        "v 2 0 0  # a trailing comment\nf -4 -1 -3 # another\n"
    )
    V, F, rep = read_mesh(p)
    assert len(V) == 5 and len(F) == 3
    assert rep["polygons_triangulated"] == 1
    assert M.is_consistently_oriented(F)
    assert np.all(Q.face_normals(V, F)[:, 2] > 0)


def test_cleaning_counts(tmp_path):
    V, F = icosahedron()
    V2 = np.concatenate([V, V[:2], [[7.0, 7, 7]]])  # 12,13 duplicate 0,1; 14 unreferenced
    F2 = F.copy()
    F2[F2 == 0] = 12  # use the duplicate of vertex 0 in some faces
    F2[:3][F2[:3] == 12] = 0
    F2 = np.concatenate([
        F2,
        F2[[4]],                # exact duplicate face
        F2[[5]][:, ::-1],       # duplicate with opposite orientation
        [[0, 0, 1]],            # collapsed face
    ])
    F2[7] = F2[7][::-1]  # one flipped face
    p = write_obj(tmp_path / "dirty.obj", V2, F2)
    V3, F3, rep = read_mesh(p)
    assert rep["vertices_welded"] == 2
    assert rep["duplicate_faces_dropped"] == 2
    assert rep["collapsed_faces_dropped"] == 1
    assert rep["unreferenced_vertices_dropped"] == 1
    assert rep["faces_flipped"] == 1
    assert len(V3) == 12 and len(F3) == 20
    assert M.is_consistently_oriented(F3)
    assert np.all(Q.dihedral_angles(V3, F3) > 0)
    assert abs(Q.angle_defect(V3, F3).sum() - 4 * np.pi) < 1e-9


def _bowtie_files(tmp_path):
    """Two triangles sharing one vertex; two icosahedra glued at one vertex (the file lists the shared
    position twice, welding joins them, as in the Utah teapot, whose handle touches the body); a
    closed icosahedron and an open fan touching it at a vertex that is also the fan's own bowtie."""
    V, F = icosahedron()
    Vb = np.array([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]])
    V2 = np.concatenate([V, V - V[0] + V[0] * 3])
    V2[12] = V2[0] * 1.0
    tip = V[0] * 1.0
    out = tip / np.linalg.norm(tip)
    side = np.cross(out, [0.0, 0, 1]) / np.linalg.norm(np.cross(out, [0.0, 0, 1]))
    up = np.cross(out, side)
    fan = tip + np.array([out + side, out + up, out - side, out - up, out + side + up])
    V3 = np.concatenate([V, fan])
    F3 = np.concatenate([F, [[0, 12, 13], [0, 14, 15], [0, 16, 12]]])  # two fans of the open part
    return {"bowtie": (write_obj(tmp_path / "bowtie.obj", Vb, [[0, 1, 2], [0, 3, 4]]), 1, 2, 6),
            "glued": (write_obj(tmp_path / "glued.obj", V2, np.concatenate([F, F + 12])), 1, 2, 24),
            "ball and fans": (write_obj(tmp_path / "fans.obj", V3, F3), 1, 3, 12 + 5 + 2)}


@pytest.mark.parametrize("case", ["bowtie", "glued", "ball and fans"])
def test_bowtie_vertices_split_into_one_per_fan(tmp_path, case):
    """Surfaces touching at one point load as separate parts: every vertex of the result has one fan
    of faces, each face keeps its corner positions, and the parts and counts are those of the fans."""
    path, split, parts, n_vertices = _bowtie_files(tmp_path)[case]
    V0, F0, _ = read_raw(path)
    V, F, rep = read_mesh(path)
    assert len(M.nonmanifold_vertices(F, len(V))) == 0
    assert rep["bowtie_vertices_split"] == split and rep["components"] == parts == M.connected_components(F, len(V))[0]
    assert len(V) == n_vertices == rep["n_vertices"] and len(F) == len(F0)
    # the same triangles in space (orientation may be flipped outward)
    def corner_sets(V, F):
        return sorted(tuple(sorted(map(tuple, V[f].round(12).tolist()))) for f in F)
    assert corner_sets(V, F) == corner_sets(np.asarray(V0), np.asarray(F0))
    assert M.is_consistently_oriented(F)


def test_split_nonmanifold_vertices_is_identity_without_bowties():
    """On a manifold mesh the split changes nothing; on a bowtie the fan with the lowest corner keeps
    the vertex and the copy's source is that vertex."""
    V, F = icosahedron()
    F2, source = M.split_nonmanifold_vertices(F, len(V))
    assert np.array_equal(F2, F) and np.array_equal(source, np.arange(len(V)))
    F2, source = M.split_nonmanifold_vertices(np.array([[0, 1, 2], [0, 3, 4]]), 5)
    assert F2.tolist() == [[0, 1, 2], [5, 3, 4]] and source.tolist() == [0, 1, 2, 3, 4, 0]


def test_zero_area_face_dropped_and_inside_out_fixed():
    V, F = icosahedron()
    mid = 0.5 * (V[F[0, 0]] + V[F[0, 1]])
    V2 = np.concatenate([V, [mid]])
    F2 = np.concatenate([F[:, ::-1], [[F[0, 0], F[0, 1], 12]]])  # collinear sliver
    V3, F3, rep = clean_mesh(V2, F2)
    assert rep["zero_area_faces_dropped"] == 1
    assert rep["components_flipped_outward"] == 1
    np.testing.assert_allclose(Q.face_normals(V3, F3), Q.face_normals(V, F), atol=1e-12)


def test_several_components_allowed(tmp_path):
    V, F = icosahedron()
    p = write_obj(tmp_path / "two.obj", np.concatenate([V, V + 5]), np.concatenate([F, F + 12]))
    V2, F2, rep = read_mesh(p)
    assert rep["components"] == 2
    assert mesh_report(V2, F2)["components"] == 2


# ----------------------------------------------------------------------------- rejection


def _bad_files(tmp_path):
    V, F = icosahedron()
    files = {}
    files["missing"] = tmp_path / "nope.obj"
    d = tmp_path / "adir.obj"
    d.mkdir()
    files["directory"] = d
    (tmp_path / "mesh.xyz").write_text("1 2 3\n")
    files["unsupported"] = tmp_path / "mesh.xyz"
    (tmp_path / "empty.obj").write_text("")
    files["empty file"] = tmp_path / "empty.obj"
    (tmp_path / "notes.obj").write_text("Dear reader,\nthis is not a mesh at all.\n")
    files["text"] = tmp_path / "notes.obj"
    (tmp_path / "garbage.ply").write_text("hello world\n")
    files["garbage ply"] = tmp_path / "garbage.ply"
    (tmp_path / "garbage.stl").write_bytes(b"\x00\x01" * 7)
    files["garbage stl"] = tmp_path / "garbage.stl"
    files["point cloud obj"] = write_obj(tmp_path / "cloud.obj", V, np.zeros((0, 3), int))
    pc = tmp_path / "cloud.ply"
    trimesh.PointCloud(V).export(pc)
    files["point cloud ply"] = pc
    Vn = V.copy()
    Vn[3, 1] = np.nan
    files["nan"] = write_obj(tmp_path / "nan.obj", Vn, F)
    Vi = V.copy()
    Vi[5, 0] = np.inf
    files["inf"] = write_obj(tmp_path / "inf.obj", Vi, F)
    files["bad index"] = write_obj(tmp_path / "idx.obj", V, np.concatenate([F, [[0, 1, 40]]]))
    files["zero area only"] = write_obj(tmp_path / "flat.obj", [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                                        [[0, 1, 2]])
    # fin: three faces on one edge
    Vf = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    files["fin"] = write_obj(tmp_path / "fin.obj", Vf, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    Vm, Fm = mobius()
    files["mobius"] = write_obj(tmp_path / "mobius.obj", Vm, Fm)
    return files


BAD = ["missing", "directory", "unsupported", "empty file", "text", "garbage ply",
       "garbage stl", "point cloud obj", "point cloud ply", "nan", "inf", "bad index",
       "zero area only", "fin", "mobius"]
EXPECT = {"missing": "does not exist", "text": "not a mesh", "point cloud obj": "point cloud",
          "point cloud ply": "point cloud", "nan": "NaN", "inf": "infinite",
          "fin": "non-manifold edge", "mobius": "non-orientable",
          "unsupported": "unsupported format", "empty file": "empty"}


@pytest.mark.parametrize("case", BAD)
def test_bad_inputs_rejected_with_one_sentence(tmp_path, case):
    path = _bad_files(tmp_path)[case]
    with pytest.raises(MeshInputError) as exc:
        read_mesh(path)
    one_sentence(exc.value, path.name)
    if case in EXPECT:
        assert EXPECT[case] in str(exc.value), str(exc.value)


# ----------------------------------------------------------------------------- writing


@pytest.mark.parametrize("ext", ["ply", "obj"])
def test_write_roundtrip_exact_and_deterministic(tmp_path, ext):
    V, F, _ = read_mesh(MESHES / "spot.obj")
    V = V + np.random.default_rng(0).normal(scale=1e-7, size=V.shape)  # full float64 digits
    a, b = tmp_path / f"a.{ext}", tmp_path / f"b.{ext}"
    write_mesh(a, V, F)
    write_mesh(b, V.copy(), F.copy())
    assert a.read_bytes() == b.read_bytes()
    V2, F2, _ = read_raw(a)
    assert np.array_equal(V2, V) and np.array_equal(F2, F)
    assert not list(tmp_path.glob("*.tmp"))


def test_write_ply_fields_readable_by_trimesh(tmp_path):
    V, F = icosahedron()
    p = write_mesh(tmp_path / "f.ply", V, F,
                   vertex_fields={"defect": Q.angle_defect(V, F), "seam": np.arange(12) % 2 == 0},
                   face_fields={"piece": np.arange(20) % 3})
    m = trimesh.load(p, process=False)
    raw = m.metadata["_ply_raw"]
    np.testing.assert_allclose(raw["vertex"]["data"]["defect"], Q.angle_defect(V, F))
    assert raw["face"]["data"]["piece"].tolist() == (np.arange(20) % 3).tolist()
    np.testing.assert_array_equal(m.vertices, V)
    with pytest.raises(ValueError):
        write_mesh(tmp_path / "g.ply", V, F, vertex_fields={"bad": np.zeros(3)})
    with pytest.raises(ValueError):
        write_mesh(tmp_path / "g.stl", V, F)


def test_obj_index_zero_and_indices_before_the_first_vertex_name_the_line(tmp_path):
    for face, needle in (("f 0 1 2", "face index 0 on line 4"), ("f -4 1 2", "face index -4 on line 4")):
        path = tmp_path / "bad.obj"
        path.write_text(f"v 0 0 0\nv 1 0 0\nv 0 1 0\n{face}\nv 1 1 0\n")
        with pytest.raises(MeshInputError, match=needle):
            read_mesh(path)


def test_non_convex_polygons_are_triangulated_without_folds(tmp_path):
    """An L-shaped hexagon and a star-shaped decagon (reflex corners at the start of the list, where a
    fan folds): every triangle faces the same way as the polygon and the areas add up to its area."""
    t = np.arange(10) * np.pi / 5 + np.pi / 5
    r = np.where(np.arange(10) % 2 == 0, 0.4, 1.0)
    polygons = {"L": np.array([[1, 1], [1, 2], [0, 2], [0, 0], [2, 0], [2, 1]], float),
                "star": np.stack([r * np.cos(t), r * np.sin(t)], axis=1)}
    for name, P in polygons.items():
        P3 = np.column_stack([P, 0.3 * P[:, 0]])              # tilted out of the xy plane
        path = tmp_path / f"{name}.obj"
        path.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in P3) + "f " + " ".join(map(str, range(1, len(P) + 1))) + "\n")
        V, F, rep = read_mesh(path)
        assert rep["polygons_triangulated"] == 1 and len(F) == len(P) - 2
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        shoelace = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
        up = np.array([-0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0)
        assert np.all(n @ up > 0), name                       # no folded triangle
        assert np.isclose(0.5 * np.linalg.norm(n, axis=1).sum(), shoelace * np.hypot(0.3, 1.0)), name


@pytest.mark.parametrize("ext, body", [
    (".off", b"OFF\n# caf\xe9 model, made in M\xfcnchen\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"),
    (".stl", b"solid caf\xe9\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
             b"endloop\nendfacet\nendsolid caf\xe9\n"),
])
def test_ascii_formats_in_any_text_encoding_are_read(tmp_path, monkeypatch, ext, body):
    """Latin-1 bytes in a comment or solid name, with no charset detector installed: the same triangle."""
    import sys

    monkeypatch.setitem(sys.modules, "charset_normalizer", None)   # `import charset_normalizer` fails
    monkeypatch.setitem(sys.modules, "chardet", None)
    path = tmp_path / f"latin1{ext}"
    path.write_bytes(body)
    V, F, _ = read_mesh(path)
    assert len(F) == 1 and np.allclose(np.sort(V, axis=0), [[0, 0, 0], [0, 0, 0], [1, 1, 0]])


@pytest.mark.parametrize("scale, needle", [(1e150, "rescale it"), (1e300, "rescale it"), (1e-12, "only"),
                                           ("offset", "move it near the origin")])
def test_extreme_coordinate_scales_get_an_honest_message(tmp_path, scale, needle):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    V = V + 1e12 if scale == "offset" else V * scale
    F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    with pytest.raises(MeshInputError, match=needle) as info:
        clean_mesh(V, F, tmp_path / "m.obj")
    assert "\n" not in str(info.value)
    clean_mesh(V / scale if scale != "offset" else V - 1e12, F)      # the same shape at a sane scale is fine


def test_cleaning_is_that_of_np_unique(tmp_path):
    """Welding (split positions, as in STL), collapsed, zero-area and duplicate faces (any orientation)
    and unreferenced vertices give what the np.unique formulation gave, bit for bit, and the same
    errors."""
    from tests.pipeline.obj_reference import clean_reference

    rng = np.random.default_rng(3)
    V0, F0, _ = read_mesh(MESHES / "spot.obj")
    V0, F0 = np.array(V0), np.array(F0)
    for k in range(30):
        V, F = V0.copy(), F0.copy()
        split = rng.random(len(F)) < rng.choice([0.0, 0.3, 1.0])
        extra = F[split].ravel()
        V = np.concatenate([V, V[extra], rng.normal(size=(3, 3))])
        F[split] = (len(V0) + np.arange(len(extra))).reshape(-1, 3)
        dup = F[rng.choice(len(F), 4)][:, rng.permutation(3)]
        mid = 0.5 * (V[F[0, 0]] + V[F[0, 1]])
        V = np.concatenate([V, [mid], -0.0 * V[:1]])
        F = np.concatenate([F, dup, [[F[1, 0], F[1, 0], F[1, 2]], [F[0, 0], F[0, 1], len(V) - 2]]])
        if k % 3 == 0:
            F[rng.random(len(F)) < 0.05] = F[rng.random(len(F)) < 0.05][:1]      # fins: an error
        F = F[rng.permutation(len(F))]
        got = want = None
        try:
            got = clean_mesh(V, F)
        except MeshInputError as err:
            got = str(err)
        try:
            want = clean_reference(V, F)
        except MeshInputError as err:
            want = str(err)
        if isinstance(want, str):
            assert got == want
        else:
            assert got[0].tobytes() == want[0].tobytes() and np.array_equal(got[1], want[1]) and got[2] == want[2]


def test_cleaning_without_a_usable_mix_sorts_the_rows(monkeypatch):
    """With every 64-bit mix equal (as if all positions and faces collided) welding and duplicate
    removal fall back to sorting the rows and give the same result."""
    import pipeline.io as io_module
    from tests.pipeline.obj_reference import clean_reference

    V, F, _ = read_mesh(MESHES / "spot.obj")
    V = np.concatenate([V, V[F[:50].ravel()]])
    F = np.concatenate([F, len(F) * 0 + 2930 + np.arange(150).reshape(-1, 3), F[:7][:, ::-1]])
    want = clean_reference(V, F)
    monkeypatch.setattr(io_module, "_MIX", np.zeros(3, dtype=np.uint64))
    got = clean_mesh(V, F)
    assert got[0].tobytes() == want[0].tobytes() and np.array_equal(got[1], want[1]) and got[2] == want[2]
    assert got[2]["vertices_welded"] == 150 and got[2]["duplicate_faces_dropped"] == 57


def test_reading_reports_its_progress():
    """``progress(fraction, what)`` runs from 0 to 1 without going back, naming the steps, and does
    not change what is read."""
    calls = []
    V, F, rep = read_mesh(MESHES / "bunny.obj", progress=lambda f, what: calls.append((f, what)))
    V0, F0, rep0 = read_mesh(MESHES / "bunny.obj")
    assert V.tobytes() == V0.tobytes() and np.array_equal(F, F0) and rep == rep0
    fractions = [f for f, _ in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0 and fractions == sorted(fractions)
    steps = {what for _, what in calls}
    assert {"reading vertices", "reading faces", "welding vertices", "finding edges", "checking vertices"} <= steps


def test_the_input_progress_bar_shows_on_a_terminal_only(tmp_path, capsys):
    """The engine's bar for reading the input: tqdm on stderr when it is a terminal, nothing when quiet
    or when stderr is a file."""
    import sys

    from pipeline.engine import InputProgress, input_mesh_artifact

    class Terminal:
        def __init__(self):
            self.text = ""

        def isatty(self):
            return True

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    term = Terminal()
    old = sys.stderr
    sys.stderr = term
    try:
        art = input_mesh_artifact(MESHES / "spot.obj", quiet=False)
        with InputProgress(quiet=True) as progress:
            assert progress is None
    finally:
        sys.stderr = old
    assert "input:" in term.text and "%" in term.text
    assert len(art.F) == 5856
    input_mesh_artifact(MESHES / "spot.obj", quiet=False)
    assert capsys.readouterr().err == ""                 # pytest's stderr is no terminal
