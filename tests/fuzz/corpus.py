"""A corpus of bad inputs, generated into a folder: broken and hostile meshes, configs and arguments.

Each case is ``(name, exit code, needle, build)``: ``build(folder)`` writes what the case needs and
returns the ``devfab`` arguments; the run must end with the exit code, one line on stderr containing
``needle``, nothing written outside ``--out`` and no cache entry for a stage that failed.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

from tests.meshdata import mobius_obj

TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
GOOD_CONFIG = "coarsen:\n  target_faces: 200\n"

Case = tuple[str, int, str, Callable[[Path], list[str]]]


def _mesh(name: str, text: str | bytes) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        path = folder / name
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        return ["run", "--input", str(path)]
    return build


def _config(text: str | bytes, *extra: str, name: str = "bad.yaml") -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        path = folder / name
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        (folder / "m.obj").write_text(TETRA)
        return ["run", str(path), *extra]
    return build


def _args(*args: str) -> Callable[[Path], list[str]]:
    def build(folder: Path) -> list[str]:
        (folder / "m.obj").write_text(TETRA)
        return [a.replace("{dir}", str(folder)) for a in args]
    return build


def _laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + "\n"


def _soup(k: int) -> str:
    out = []
    for i in range(k):
        x = 3.0 * i
        out.append(f"v {x} 0 0\nv {x + 1} 0 0\nv {x} 1 0\n")
    out += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}\n" for i in range(k)]
    return "".join(out)


def _fifo(folder: Path) -> list[str]:
    path = folder / "pipe.obj"
    os.mkfifo(path)
    return ["run", "--input", str(path)]


def _dangling_link(folder: Path) -> list[str]:
    (folder / "link.obj").symlink_to(folder / "nowhere.obj")
    return ["run", "--input", str(folder / "link.obj")]


def _dir_input(folder: Path) -> list[str]:
    (folder / "dir.obj").mkdir()
    return ["run", "--input", str(folder / "dir.obj")]


def _scaled(scale: float, offset: float = 0.0) -> str:
    pts = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)]
    v = "".join(f"v {x * scale + offset!r} {y * scale + offset!r} {z * scale + offset!r}\n" for x, y, z in pts)
    return v + "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def _binary_stl_truncated() -> bytes:
    import struct

    return b"\0" * 80 + struct.pack("<I", 1000) + b"\0" * 60


def cases() -> list[Case]:
    meshes: list[Case] = [
        ("empty.obj", 3, "empty file", _mesh("empty.obj", "")),
        ("text.obj", 3, "no vertices and no faces", _mesh("text.obj", "this is not a mesh at all\n")),
        ("comments.obj", 3, "no vertices and no faces", _mesh("comments.obj", "# only\n# comments\n")),
        ("points.obj", 3, "point cloud", _mesh("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n")),
        ("faces_only.obj", 3, "face", _mesh("faces_only.obj", "f 1 2 3\n")),
        ("nan.obj", 3, "NaN", _mesh("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("inf.obj", 3, "infinite", _mesh("inf.obj", "v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("overflow.obj", 3, "infinite", _mesh("overflow.obj", "v 0 0 0\nv 1e400 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("fin.obj", 3, "non-manifold edge",
         _mesh("fin.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n")),
        ("mobius.obj", 3, "non-orientable", _mesh("mobius.obj", mobius_obj())),
        ("index_zero.obj", 3, "face index 0 on line 4", _mesh("index_zero.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n")),
        ("index_high.obj", 3, "missing vertices", _mesh("index_high.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")),
        ("index_before.obj", 3, "face index -5", _mesh("index_before.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf -5 1 2\n")),
        ("bad_vertex.obj", 3, "unreadable vertex on line 2", _mesh("bad_vertex.obj", "v 0 0 0\nv 1 x 0\nv 0 1 0\nf 1 2 3\n")),
        ("short_vertex.obj", 3, "fewer than 3 coordinates", _mesh("short_vertex.obj", "v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")),
        ("bad_face.obj", 3, "unreadable face on line 4", _mesh("bad_face.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 two 3\n")),
        ("collinear.obj", 3, "no faces with nonzero area",
         _mesh("collinear.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")),
        ("one_point.obj", 3, "all its vertices at one point", _mesh("one_point.obj", "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n")),
        ("huge.obj", 3, "rescale it", _mesh("huge.obj", _scaled(1e150))),
        ("enormous.obj", 3, "rescale it", _mesh("enormous.obj", _scaled(1e300))),
        ("tiny.obj", 3, "units across", _mesh("tiny.obj", _scaled(1e-12))),
        ("far.obj", 3, "move it near the origin", _mesh("far.obj", _scaled(1.0, 1e12))),
        ("soup.obj", 3, "separate parts", _mesh("soup.obj", _soup(1500))),
        ("garbage.stl", 3, "binary STL whose header announces", _mesh("garbage.stl", b"\x00\x01garbage")),
        ("truncated.stl", 3, "header announces 1,000 triangles", _mesh("truncated.stl", _binary_stl_truncated())),
        ("bad_header.ply", 3, "no triangle faces", _mesh("bad_header.ply", "ply\nformat nonsense 1.0\nend_header\n")),
        ("point_cloud.ply", 3, "point cloud",
         _mesh("point_cloud.ply", "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
                                  "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")),
        ("bad_counts.off", 3, "could not be parsed", _mesh("bad_counts.off", "OFF\n9 9 0\n0 0 0\n")),
        ("unsupported.xyz", 3, "unsupported format", _mesh("unsupported.xyz", TETRA)),
        ("no_extension", 3, "unsupported format", _mesh("no_extension", TETRA)),
        ("directory", 3, "is a directory", _dir_input),
        ("fifo", 3, "not a regular file", _fifo),
        ("dev_zero", 3, "not a regular file", lambda f: ["run", "--input", "/dev/zero"]),
        ("dev_null", 3, "not a regular file", lambda f: ["run", "--input", "/dev/null"]),
        ("missing", 3, "does not exist", lambda f: ["run", "--input", str(f / "gone.obj")]),
        ("dangling_link", 3, "does not exist", _dangling_link),
    ]
    configs: list[Case] = [
        ("unknown_top_key", 2, "unknown key 'colour'", _config("colour: red\n")),
        ("unknown_stage_key", 2, "did you mean 'target_faces'", _config("coarsen:\n  target_face: 100\n")),
        ("typo_stage", 2, "did you mean 'coarsen'", _config("corsen:\n  target_faces: 100\n")),
        ("wrong_type", 2, "coarsen.target_faces", _config("coarsen:\n  target_faces: many\n")),
        ("too_few_faces", 2, "coarsen.target_faces", _config("coarsen:\n  target_faces: 5\n")),
        ("negative", 2, "coarsen.remesh_iterations", _config("coarsen:\n  remesh_iterations: -1\n")),
        ("section_scalar", 2, "must be a mapping", _config("coarsen: 7\n")),
        ("yaml_syntax", 2, "invalid YAML", _config("coarsen: [1, 2\n")),
        ("yaml_tab", 2, "invalid YAML", _config("coarsen:\n\ttarget_faces: 100\n")),
        ("top_list", 2, "must be a mapping", _config("- a\n- b\n")),
        ("top_scalar", 2, "must be a mapping", _config("42\n")),
        ("duplicate_key", 2, "given twice", _config("coarsen:\n  target_faces: 100\n  target_faces: 200\n")),
        ("billion_laughs", 2, "expands to more than", _config(_laughs())),
        ("self_alias", 2, "refers to the node that contains it", _config("coarsen: &x {target_faces: 200, a: *x}\n")),
        ("deep_nesting", 2, "nests deeper than", _config("coarsen: " + "[" * 5000 + "]" * 5000 + "\n")),
        ("nul_bytes", 2, "NUL bytes", _config(b"coarsen:\n  target_faces: 200\x00\n")),
        ("latin1_config", 2, "UTF-8", _config(b"name: caf\xe9\n")),
        ("huge_config", 2, "too large", _config("# " + "x" * (1 << 21) + "\n")),
        ("long_name", 2, "must be 1-64", _config("name: " + "a" * 300 + "\n")),
        ("nul_name", 2, "must be 1-64", _config('name: "a\\0b"\n')),
        ("cache_name", 2, "reserved", _config("name: cache\n")),
        ("dotdot_name", 2, "must be 1-64", _config("name: ../escape\n")),
        ("hidden_name", 2, "must be 1-64", _config("name: .hidden\n")),
        ("space_name", 2, "must be 1-64", _config("name: my run\n")),
        ("number_name", 2, "must be 1-64", _config("name: 12.5\n")),
        ("input_number", 2, "must be a path", _config("input: 12\n")),
        ("input_missing", 3, "does not exist", _config("input: gone.obj\n")),
        ("empty_rounds", 2, "develop.rounds", _config("develop:\n  rounds: []\n")),
        ("bad_energy", 2, "develop.rounds.0.energy", _config("develop:\n  rounds:\n    - energy: wobbly\n")),
        ("cut_metric", 2, "cannot both be 0", _config("cut:\n  a: 0\n  b: 0\n")),
        ("seven_subdivisions", 2, "faces",
         _config("develop:\n  rounds:\n" + "".join("    - {subdivide_before: true, max_iterations: 1}\n" for _ in range(7)))),
        ("config_dir", 2, "not a regular file", lambda f: ["run", str(f)]),
        ("config_missing", 2, "not found", lambda f: ["run", str(f / "none.yaml")]),
        ("validate_laughs", 2, "expands to more than", lambda f: (f / "l.yaml").write_text(_laughs()) and ["validate", str(f / "l.yaml")]),
    ]
    arguments: list[Case] = [
        ("set_no_equals", 2, "expected stage.key=value", _args("run", "--input", "{dir}/m.obj", "--set", "coarsen.target_faces")),
        ("set_empty_key", 2, "key before '=' is empty", _args("run", "--input", "{dir}/m.obj", "--set", "=3")),
        ("set_through_value", 2, "is a value", _args("run", "--input", "{dir}/m.obj", "--set", "coarsen.target_faces.a.b=1")),
        ("set_index_range", 2, "out of range", _args("run", "--input", "{dir}/m.obj", "--set", "develop.rounds.9.energy=cov")),
        ("set_unknown", 2, "coarsen.nope", _args("run", "--input", "{dir}/m.obj", "--set", "coarsen.nope=1")),
        ("until_unknown", 2, "is not a stage", _args("run", "--input", "{dir}/m.obj", "--until", "devlop")),
        ("out_empty", 2, "give the folder", _args("run", "--input", "{dir}/m.obj", "--out", "")),
        ("out_file", 2, "existing file", lambda f: (f / "m.obj").write_text(TETRA) and (f / "taken").write_text("x")
         and ["run", "--input", str(f / "m.obj"), "--out", str(f / "taken")]),
        ("out_dev_null", 2, "existing file", _args("run", "--input", "{dir}/m.obj", "--out", "/dev/null")),
        ("out_proc", 2, "cannot write there", _args("run", "--input", "{dir}/m.obj", "--out", "/proc/devfab-x")),
        ("unknown_command", 2, "devfab", _args("frobnicate")),
        ("report_not_a_run", 2, "not a devfab run folder", _args("report", "{dir}")),
        ("inspect_missing", 3, "does not exist", _args("inspect", "{dir}/gone.obj")),
        ("inspect_fifo", 3, "not a regular file", lambda f: (os.mkfifo(f / "p.obj"), ["inspect", str(f / "p.obj")])[1]),
    ]
    return meshes + configs + arguments
