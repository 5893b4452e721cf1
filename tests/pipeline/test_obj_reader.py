"""The vectorised OBJ reader (pipeline.obj_reader via pipeline.io) against the per-line reader it
replaced (tests/pipeline/obj_reference.py): same vertices (bit for bit), faces, report and error
message on the test meshes and on thousands of generated files full of what real and broken files
hold; line numbers name the physical line also after a continuation."""

from __future__ import annotations

import random
import re
from pathlib import Path

import numpy as np
import pytest

from pipeline.errors import MeshInputError
from pipeline.io import read_raw
from pipeline.obj_reader import parse_obj
from tests.meshdata import MESHES
from tests.pipeline.obj_reference import read_obj_reference


def outcome(reader, path: Path):
    """``("ok", V bits, F, report)`` or ``("error", message)``."""
    try:
        V, F, info = reader(path)
    except MeshInputError as err:
        return "error", str(err)
    except OverflowError:           # the old reader on an index beyond int64
        return ("crash",)
    info = {k: v for k, v in info.items() if k != "format"}
    return "ok", np.asarray(V, np.float64).view(np.uint64).tobytes(), np.asarray(F).tolist(), V.shape, info


def assert_same(path: Path, mask_line_numbers: bool = False):
    new, old = outcome(read_raw, path), outcome(read_obj_reference, path)
    if old == ("crash",):           # now such an index points to no vertex, which cleaning reports
        assert new[0] == "ok" and np.max(new[2], initial=0) >= 2**62
        return
    if mask_line_numbers and new[0] == old[0] == "error":
        new, old = (re.sub(r"line \d+", "line N", x[1]) for x in (new, old))
    assert new == old, (path.read_bytes()[:2000], new[:1], old[:1])


@pytest.mark.parametrize("name", ["bunny.obj", "spot.obj", "mountain.obj", "hemisphere.obj", "cone.obj"])
def test_the_test_meshes_read_as_before(name):
    assert_same(MESHES / name)


# ----------------------------------------------------------------------------- generated files

NUMBERS = ["0", "1", "-1", "+2", "0.5", "-0.25", ".5", "-.5", "5.", "1e3", "1E-3", "-2.5e+07", "007", "-0",
           "0.1000000000000000055511151231257827021181583404541015625", "2.2250738585072011e-308", "1e400",
           "-1e400", "1e-400", "123456789012345678901234567890"]
BAD_NUMBERS = ["x", "1.2.3", "1e", "1e+", "-", "+", ".", "e5", "1-2", "--1", "nan", "inf", "-Infinity", "1_0",
               "\u0661", "1,5", "0x10", "1e5.3", "1e5e5", "+.e1", "nan(1)", "\u00a0", "1\x00"]
SEPS = [" ", " ", " ", "  ", "\t", " \t "]


def number(rng: random.Random) -> str:
    r = rng.random()
    if r < 0.55:
        return repr(rng.uniform(-10, 10))
    if r < 0.75:
        return f"{rng.uniform(-1, 1):.{rng.randint(0, 9)}f}"
    if r < 0.85:
        return f"{rng.uniform(-1e6, 1e6):.{rng.randint(0, 12)}e}"
    if r < 0.97:
        return rng.choice(NUMBERS)
    return rng.choice(BAD_NUMBERS)


def index(rng: random.Random, nv: int) -> str:
    r = rng.random()
    if r < 0.01:
        i = rng.choice(["0", "-0", "+0", "x", "", "-", "+", "1-2", "99999999999999999999", "0001", "+3", "1.5",
                        f"-{nv + 1}", str(10**19), str(-(10**19)), "1_2", "\u0663"])
    elif r < 0.15 and nv:
        i = str(-rng.randint(1, nv))
    else:
        i = str(rng.randint(1, max(nv + 2, 1)))
    tail = rng.choice(["", "", "", "/1", "/1/2", "//3", "/", "/x", "/-1/-1", "//"])
    return i + tail


def line(rng: random.Random, nv: int) -> str:
    r = rng.random()
    sep = rng.choice(SEPS)
    if r < 0.4:
        k = rng.choice([3, 3, 3, 3, 4, 6, 2, 1, 0, 7])
        body = "v" + "".join(sep + number(rng) for _ in range(k))
    elif r < 0.8:
        k = rng.choice([3, 3, 3, 3, 4, 4, 5, 6, 8, 2, 1, 0, 12, 20])
        body = "f" + "".join(rng.choice(SEPS) + index(rng, nv) for _ in range(k))
    else:
        body = rng.choice(["", "# a comment", "vt 0.5 0.5", "vn 0 0 1", "g group", "o object", "usemtl m",
                           "mtllib a\\b.mtl", "s off", "   ", "\t", "vertex 1 2 3", "v1 2 3", "fo 1 2 3",
                           "v#c", "f#", "#v 1 2 3", "\x1fv 1 2 3", "\x00", "caf\u00e9", "vp 0.1"])
    if rng.random() < 0.03:
        body = rng.choice([" ", "\t", "\u00a0", "\u3000", "\x1f"]) + body
    if rng.random() < 0.05:
        body += rng.choice([" # trailing", "#", " #\u00e9", "\t# x"])
    if rng.random() < 0.01:
        body += rng.choice(["\u00e9", "\u00a0", "\x00", "\x7f"])
    return body


def obj_file(rng: random.Random, nlines: int, line_break: str = "\n", continuations: bool = False) -> bytes:
    out, nv = [], 0
    for _ in range(nlines):
        text = line(rng, nv)
        nv += text.startswith("v ") or text.startswith("v\t")
        out.append(text)
        if continuations and rng.random() < 0.05:
            out[-1] += "\\"
    ends = [line_break] * len(out)
    data = "".join(t + e for t, e in zip(out, ends))
    if rng.random() < 0.2:
        data = data.rstrip("\n\r")
    return data.encode("utf-8")


@pytest.mark.parametrize("seed", range(40))
def test_generated_files_read_as_before(tmp_path, seed):
    rng = random.Random(seed)
    for k in range(40):
        path = tmp_path / f"g{k}.obj"
        path.write_bytes(obj_file(rng, rng.choice([5, 20, 60, 200])))
        assert_same(path)


@pytest.mark.parametrize("seed", range(8))
def test_generated_files_with_other_line_breaks_read_as_before(tmp_path, seed):
    rng = random.Random(1000 + seed)
    for k, brk in enumerate(["\r\n", "\r", "\x0c", "\u2028", "\r\n", "\x0b\n", "\x85", "\n\x1e"] * 3):
        path = tmp_path / f"b{k}.obj"
        path.write_bytes(obj_file(rng, rng.choice([10, 50]), line_break=brk))
        assert_same(path)


@pytest.mark.parametrize("seed", range(8))
def test_generated_files_with_continuations_read_as_before(tmp_path, seed):
    """The records are those of the old reader; an error names its line as the old one did not (it
    counted the lines after joining continuations, so every continuation shifted the numbers)."""
    rng = random.Random(2000 + seed)
    for k in range(30):
        path = tmp_path / f"c{k}.obj"
        path.write_bytes(obj_file(rng, rng.choice([10, 50]), line_break=rng.choice(["\n", "\r\n"]),
                                  continuations=True))
        assert_same(path, mask_line_numbers=True)


def test_bytes_that_are_not_utf8_read_as_before(tmp_path):
    path = tmp_path / "latin1.obj"
    path.write_bytes(b"# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0 \xff\nv 0 0 1\ng M\xfcnchen\nf 1 2 4\n\xe9f 1 2 3\n")
    assert_same(path)


def test_an_error_after_a_continuation_names_the_physical_line(tmp_path):
    path = tmp_path / "cont.obj"
    path.write_text("v 0 0 \\\n0\nv 1 0 0\nv 0 1 0\nf 1 2 \\\n 3\nf 0 1 2\n")
    with pytest.raises(MeshInputError, match="face index 0 on line 7"):
        read_raw(path)
    path.write_bytes(b"v 0 0 \\\r\n0\r\nv 1 x 0\r\n")
    with pytest.raises(MeshInputError, match="unreadable vertex on line 3"):
        read_raw(path)


def test_quads_and_polygons_triangulate_as_before(tmp_path):
    """Convex quads (fanned together), non-convex and nearly straight polygons (one by one), polygons
    far from the origin and with out-of-range indices."""
    rng = np.random.default_rng(5)
    n = 400
    V = rng.normal(size=(n, 3))
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"v {x + 1e7!r} {y!r} {z!r}" for x, y, z in (0.01 * V).tolist()]
    t = np.linspace(0, 2 * np.pi, 9)[:-1]
    ring = np.stack([np.cos(t), np.sin(t), 0 * t], 1)
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in np.concatenate([ring, ring * [1, 1e-9, 1]]).tolist()]
    for _ in range(600):
        k = int(rng.choice([4, 4, 4, 5, 6, 8, 17]))
        base = int(rng.choice([0, n]))
        idx = base + rng.choice(n, size=k, replace=False) + 1
        lines.append("f " + " ".join(map(str, idx)))
    lines.append("f " + " ".join(str(2 * n + 1 + i) for i in range(8)))       # a regular octagon
    lines.append("f " + " ".join(str(2 * n + 9 + i) for i in range(8)))       # a flattened one
    lines.append("f 1 2 3 99999")                                             # out of range: fanned
    path = tmp_path / "poly.obj"
    path.write_text("\n".join(lines) + "\n")
    assert_same(path)


@pytest.mark.parametrize("seed", range(6))
def test_small_chunks_give_the_records_of_one_chunk(seed):
    """Chunk boundaries anywhere (chunks of 1 to 7 lines), deferred lines in any chunk."""
    rng = random.Random(3000 + seed)
    for _ in range(20):
        data = obj_file(rng, 80)
        try:
            whole = parse_obj(data)
        except ValueError as err:
            for size in (1, 2, 7):
                with pytest.raises(ValueError) as again:
                    parse_obj(data, chunk_lines=size)
                assert str(again.value) == str(err)
            continue
        for size in (1, 2, 7):
            part = parse_obj(data, chunk_lines=size)
            assert part.V.tobytes() == whole.V.tobytes() and part.indices.tolist() == whole.indices.tolist()
            assert part.counts.tolist() == whole.counts.tolist() and part.short_faces == whole.short_faces
