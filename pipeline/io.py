"""Reading, validating and cleaning input meshes; writing meshes (optionally with fields).

``read_mesh(path)`` reads OBJ, PLY, STL or OFF *geometry only* (texture coordinates and normals
never split vertices), welds exactly coincident vertices, drops collapsed / zero-area /
duplicate faces and unreferenced vertices, makes the orientation consistent (and outward for
closed components), and rejects unusable input with a one-sentence :class:`MeshInputError`
naming the file, the problem and the fix.

``write_mesh(path, V, F)`` writes PLY (binary, float64 positions, optional per-vertex / per-face
fields) or OBJ (ASCII, round-trip exact floats); the bytes depend only on the arrays.

The topology and quality summary of a mesh (``devfab inspect``) is
:func:`pipeline.geometry.core.report.mesh_report`.
"""

from __future__ import annotations

import os
import stat
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipeline.errors import MeshInputError
from pipeline.geometry.core import topology as _mesh
from pipeline.geometry.core.mesh import Mesh
from pipeline.geometry.core import quantities as _q
from pipeline.obj_reader import ObjLineError, parse_obj

__all__ = [
    "SUPPORTED_FORMATS",
    "LoadedMesh",
    "read_mesh",
    "read_raw",
    "clean_mesh",
    "validate_mesh",
    "write_mesh",
]

SUPPORTED_FORMATS = (".obj", ".ply", ".stl", ".off")
MAX_INPUT_BYTES = 4 << 30   # a few million faces take ~0.2 GB as OBJ; beyond this, decimate first

# coordinate scales where float64 geometry is sound (see check_coordinate_scale)
MIN_DIAGONAL, MAX_DIAGONAL, MAX_OFFSET_RATIO = 1e-9, 1e12, 1e8
# more separate parts than this is a triangle soup, not a model to develop
MAX_COMPONENTS = 1000
# faces with area <= ZERO_AREA_REL * (bbox diagonal)^2 count as zero-area
ZERO_AREA_REL = 1e-14


@dataclass(frozen=True, eq=False)
class LoadedMesh:
    """A cleaned, validated input mesh: ``V (n,3) float64``, ``F (m,3) int64`` and a ``report``
    dict of what was read and repaired.  Unpacks as ``V, F, report = read_mesh(path)``."""

    V: np.ndarray
    F: np.ndarray
    report: dict[str, Any] = field(default_factory=dict)

    def __iter__(self):
        return iter((self.V, self.F, self.report))

    @property
    def mesh(self) -> Mesh:
        return Mesh(self.V, self.F)


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------


def _fail(path, problem: str, fix: str) -> MeshInputError:
    return MeshInputError(f"Input mesh '{path}' {problem}; {fix}.")


def _n(count: int, noun: str, plural: str | None = None) -> str:
    """``"1 vertex"`` / ``"3 vertices"``."""
    return f"{count} {noun if count == 1 else (plural or noun + 's')}"


def polygon_triangles(P: np.ndarray) -> np.ndarray:
    """Triangles ``(k-2, 3)`` of local indices covering the simple polygon with corners ``P (k,3)``,
    without folds: the polygon is projected onto its Newell plane; a convex one is fanned from corner
    0 (as every modeller does), a non-convex one is ear-clipped (an ear: a convex corner whose triangle
    holds no other corner). A Python loop over the corners of one polygon: only faces with more than
    three sides get here, and they are rare and short."""
    k = len(P)
    fan = np.stack([np.zeros(k - 2, np.int64), np.arange(1, k - 1), np.arange(2, k)], axis=1)
    nx = np.sum((P[:, 1] - np.roll(P[:, 1], -1)) * (P[:, 2] + np.roll(P[:, 2], -1)))
    ny = np.sum((P[:, 2] - np.roll(P[:, 2], -1)) * (P[:, 0] + np.roll(P[:, 0], -1)))
    nz = np.sum((P[:, 0] - np.roll(P[:, 0], -1)) * (P[:, 1] + np.roll(P[:, 1], -1)))
    n = np.array([nx, ny, nz])
    if not np.linalg.norm(n) > 0:
        return fan                                   # degenerate: zero-area faces are dropped later
    n /= np.linalg.norm(n)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    Q = np.stack([P @ u, P @ np.cross(n, u)], axis=1)   # (u, n×u, n) is right-handed: counter-clockwise
    e0, e1 = np.roll(Q, -1, axis=0) - Q, np.roll(Q, -2, axis=0) - np.roll(Q, -1, axis=0)
    turn = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
    if np.all(turn >= 0):
        return fan
    cross = lambda a, b, c: (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])  # noqa: E731
    left, out = list(range(k)), []
    while len(left) > 3:
        m = len(left)
        for j in range(m):
            a, b, c = left[j - 1], left[j], left[(j + 1) % m]
            if cross(Q[a], Q[b], Q[c]) <= 0:
                continue                              # reflex (or straight) corner: not an ear
            inside = any(cross(Q[a], Q[b], Q[x]) >= 0 and cross(Q[b], Q[c], Q[x]) >= 0 and cross(Q[c], Q[a], Q[x]) >= 0
                         for x in left if x not in (a, b, c))
            if not inside:
                out.append((a, b, c))
                left.pop(j)
                break
        else:                                         # no ear (self-intersecting outline): fan the rest
            out += [(left[0], left[i], left[i + 1]) for i in range(1, len(left) - 1)]
            left = []
    if len(left) == 3:
        out.append(tuple(left))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


def _fan_positions(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (t,3), first triangle of each polygon)``: the fan ``(0, j, j+1)`` of every polygon
    of ``counts`` corners, as positions into the concatenated corner list."""
    first = np.cumsum(counts) - counts
    ntri = counts - 2
    tri_first = np.cumsum(ntri) - ntri
    rec = np.repeat(np.arange(len(counts)), ntri)
    j = np.arange(int(ntri.sum())) - tri_first[rec] + 1
    base = first[rec]
    return np.stack([base, base + j, base + j + 1], axis=1), tri_first


def _surely_convex(P: np.ndarray) -> np.ndarray:
    """``(g,) bool`` for polygons ``P (g,k,3)``: True where :func:`polygon_triangles` certainly finds the
    polygon convex and fans it. The test is that of polygon_triangles (Newell plane, turn of every
    corner in it) computed relative to the first corner, with a margin far above the rounding of
    polygon_triangles' own arithmetic in absolute coordinates (about k·ε·|P|·|edge|); a polygon
    within the margin is left to polygon_triangles itself."""
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):   # inf/nan: not surely convex
        return _convex_beyond_margin(P)


def _convex_beyond_margin(P: np.ndarray) -> np.ndarray:
    R = P - P[:, :1]
    nxt = np.roll(R, -1, axis=1)
    n = np.stack([np.sum((R[..., 1] - nxt[..., 1]) * (R[..., 2] + nxt[..., 2]), axis=1),
                  np.sum((R[..., 2] - nxt[..., 2]) * (R[..., 0] + nxt[..., 0]), axis=1),
                  np.sum((R[..., 0] - nxt[..., 0]) * (R[..., 1] + nxt[..., 1]), axis=1)], axis=1)
    edge = np.linalg.norm(nxt - R, axis=2).max(axis=1)
    margin = 1e-9 * edge * (np.abs(P).max(axis=(1, 2)) + edge)
    size = np.linalg.norm(n, axis=1)
    n = n / np.where(size > 0, size, 1.0)[:, None]
    ref = np.where((np.abs(n[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    u = np.cross(n, ref)
    u /= np.maximum(np.linalg.norm(u, axis=1), 1e-300)[:, None]
    w = np.cross(n, u)
    Q = np.stack([np.einsum("gkc,gc->gk", R, u), np.einsum("gkc,gc->gk", R, w)], axis=2)
    e0 = np.roll(Q, -1, axis=1) - Q
    e1 = np.roll(e0, -1, axis=1)
    turn = e0[..., 0] * e1[..., 1] - e0[..., 1] * e1[..., 0]
    return (size > margin) & np.all(turn > margin[:, None], axis=1)


def _triangulate(V: np.ndarray, indices: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, int]:
    """Triangles of the faces given as concatenated vertex ``indices`` with ``counts`` corners each
    (:func:`polygon_triangles` for those with more than three sides, fanned when any index is out of
    range); returns ``(F, number of polygons with more than 3 sides)``. Polygons of up to 16 corners are
    tested for convexity together (:func:`_surely_convex`): a surely convex one is fanned, as
    polygon_triangles would; the others go through it one by one."""
    if len(counts) == 0:
        return np.zeros((0, 3), np.int64), 0
    if np.all(counts == 3):
        return indices.reshape(-1, 3), 0
    pos, tri_first = _fan_positions(counts)
    first = np.cumsum(counts) - counts
    poly = np.flatnonzero(counts > 3)
    valid = np.ones(len(counts), dtype=bool)
    bad_corner = (indices < 0) | (indices >= len(V))
    if bad_corner.any():
        valid = np.bincount(np.repeat(np.arange(len(counts)), counts)[bad_corner], minlength=len(counts)) == 0
    clip = [np.zeros(0, dtype=np.int64)]
    for k in np.unique(counts[poly]).tolist():
        group = poly[(counts[poly] == k) & valid[poly]]
        if k > 16:
            clip.append(group)
            continue
        for s in range(0, len(group), 250_000):
            g = group[s:s + 250_000]
            P = V[indices[first[g][:, None] + np.arange(k)]]
            clip.append(g[~_surely_convex(P)])
    for p in np.sort(np.concatenate(clip)).tolist():
        k = int(counts[p])
        local = polygon_triangles(V[indices[first[p]:first[p] + k]])
        pos[tri_first[p]:tri_first[p] + k - 2] = first[p] + local
    return indices[pos], len(poly)


def _read_obj(path: Path, progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Geometry-only OBJ reader (:func:`pipeline.obj_reader.parse_obj`): ``v`` and ``f`` records;
    ``vt``/``vn``/groups/materials are ignored, so texture seams never split vertices.  Handles
    ``v/vt/vn`` index forms, negative (relative) indices, polygons (convex ones fanned, others
    ear-clipped: no folded triangles) and ``\\`` line continuations. Index 0, and a relative index
    reaching before the first vertex, are errors naming the line."""
    try:
        data = path.read_bytes()
    except OSError as err:  # pragma: no cover - checked before
        raise _fail(path, f"cannot be read ({err.strerror})", "check the path and permissions")
    try:
        rec = parse_obj(data, progress=progress)
    except ObjLineError as err:
        raise _fail(path, err.problem, "fix or remove that line") from None
    del data
    F, npoly = _triangulate(rec.V, rec.indices, rec.counts)
    return rec.V, F, {"polygons_triangulated": npoly, "short_faces_ignored": rec.short_faces}


def _is_text_mesh(data: bytes, ext: str) -> bool:
    """Whether the file is one of the ASCII formats: OFF, ASCII PLY, or ASCII STL (``solid`` at the
    start and a size that is not a binary STL's 84 + 50·n bytes)."""
    if ext == ".off":
        return True
    if ext == ".ply":
        return b"format ascii" in data[:512]
    if ext == ".stl":
        n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
        return data[:5].lower() == b"solid" and len(data) != 84 + 50 * n
    return False


def _check_binary_stl(data: bytes, path: Path) -> None:
    """A binary STL is an 80-byte header, a triangle count n and 50 bytes per triangle: refuse one
    whose size does not match (a truncated download), which a parser would otherwise misread."""
    n = int.from_bytes(data[80:84], "little") if len(data) >= 84 else -1
    if len(data) < 84 or len(data) != 84 + 50 * n:
        held = max(len(data) - 84, 0) // 50
        raise _fail(path, f"is a binary STL whose header announces {max(n, 0):,} triangles but whose "
                    f"{len(data):,} bytes hold {held:,} (truncated, or not an STL)", "export it again")


def text_as_ascii(data: bytes) -> bytes:
    """A text file's bytes with every non-ASCII character (in comments, solid names, headers written
    in any encoding: UTF-8, Latin-1, cp1252...) replaced by ``?``; the numbers are ASCII in every
    encoding these formats allow, so the geometry is unchanged."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")   # every byte is a character: never fails
    return text.encode("ascii", errors="replace")


def _read_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    import io as _io

    import trimesh

    data = path.read_bytes()
    text = _is_text_mesh(data, path.suffix.lower())
    if path.suffix.lower() == ".stl" and not text:
        _check_binary_stl(data, path)
    source = _io.BytesIO(text_as_ascii(data)) if text else _io.BytesIO(data)
    try:
        loaded = trimesh.load(source, file_type=path.suffix.lower()[1:], process=False, maintain_order=True,
                              skip_materials=True)
    except Exception as err:  # trimesh raises many types for garbage input
        msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise _fail(
            path,
            f"could not be parsed as {path.suffix[1:].upper()} ({msg[:80]})",
            "export it again as a valid OBJ, PLY, STL or OFF triangle mesh",
        ) from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            others = list(loaded.geometry.values())
            if others and isinstance(others[0], trimesh.PointCloud):
                n = sum(len(g.vertices) for g in others)
                raise _fail(path, f"is a point cloud ({n} points, no faces)",
                            "reconstruct a surface (for example by Poisson reconstruction) and export it as a triangle mesh")
            raise _fail(path, "contains no triangle faces",
                        "export the surface as a triangle mesh")
        Vs, Fs, off = [], [], 0
        for g in geoms:
            Vs.append(np.asarray(g.vertices, dtype=np.float64))
            Fs.append(np.asarray(g.faces, dtype=np.int64) + off)
            off += len(g.vertices)
        return np.concatenate(Vs), np.concatenate(Fs), {}
    if isinstance(loaded, trimesh.PointCloud):
        raise _fail(path, f"is a point cloud ({len(loaded.vertices)} points, no faces)",
                    "reconstruct a surface (for example by Poisson reconstruction) and export it as a triangle mesh")
    if not isinstance(loaded, trimesh.Trimesh):
        raise _fail(path, f"holds a {type(loaded).__name__}, not a triangle mesh",
                    "export the surface as a triangle mesh")
    V = np.asarray(loaded.vertices, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(loaded.faces, dtype=np.int64).reshape(-1, 3)
    return V, F, {}


def check_mesh_file(path) -> int:
    """Check, without reading it, that ``path`` can be an input mesh: it exists, is a regular file
    (not a folder, device, FIFO or socket, which could block or never end), is readable, has a
    supported extension and a size in (0, MAX_INPUT_BYTES]. Returns the size in bytes; raises
    :class:`MeshInputError` (exit code 3) saying what is wrong and how to fix it."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise _fail(path, "does not exist", "check the path (it is resolved relative to the config file, "
                    "or to the current directory for --input)") from None
    except OSError as err:
        raise _fail(path, f"cannot be opened ({err.strerror})", "check the path and permissions") from None
    if stat.S_ISDIR(info.st_mode):
        raise _fail(path, "is a directory, not a file", "pass the path of an OBJ, PLY, STL or OFF file")
    if not stat.S_ISREG(info.st_mode):
        raise _fail(path, "is not a regular file (a device, pipe or socket)",
                    "pass the path of an OBJ, PLY, STL or OFF file saved on disk")
    if not os.access(path, os.R_OK):
        raise _fail(path, "is not readable", "check the file permissions")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        raise _fail(path, f"has unsupported format '{ext or '(none)'}'",
                    "convert it to OBJ, PLY, STL or OFF")
    if info.st_size == 0:
        raise _fail(path, "is an empty file", "export the mesh again")
    if info.st_size > MAX_INPUT_BYTES:
        raise _fail(path, f"is {info.st_size / 2**30:.1f} GiB, more than the {MAX_INPUT_BYTES / 2**30:.0f} GiB "
                    "devfab reads", "decimate it in a mesh editor first")
    return int(info.st_size)


def read_raw(path, progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read vertex positions and triangles as stored (no cleaning); raises
    :class:`MeshInputError` for a missing / unreadable / unsupported / unparsable file.
    ``progress(fraction done, what)`` is called as an OBJ file is parsed."""
    path = Path(path)
    check_mesh_file(path)
    ext = path.suffix.lower()
    if ext == ".obj":
        V, F, info = _read_obj(path, progress)
    else:
        V, F, info = _read_trimesh(path)
    info = {"format": ext[1:], **info}
    return V, F, info


def _no_progress(fraction: float, what: str) -> None:
    pass


def _scaled_progress(progress, lo: float, hi: float):
    """``progress`` with the fractions of a part of the work mapped to ``[lo, hi]`` of the whole."""
    if progress is None:
        return None
    return lambda fraction, what: progress(lo + (hi - lo) * fraction, what)


def clean_mesh(V, F, path="<arrays>", progress=None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Validate and repair raw arrays; see :func:`read_mesh` for the steps.  ``path`` is only
    used in error messages; ``progress(fraction done, what)`` is called before each step."""
    advance = progress or _no_progress
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    rep: dict[str, Any] = {"vertices_in": int(len(V)), "faces_in": int(len(F))}
    if len(F) == 0:
        if len(V) == 0:
            raise _fail(path, "contains no vertices and no faces, so it is not a mesh",
                        "pass a triangle mesh file (OBJ, PLY, STL or OFF)")
        raise _fail(path, f"has {len(V)} vertices but no faces (a point cloud, not a surface)",
                    "reconstruct a surface (for example by Poisson reconstruction) and export it as a triangle mesh")
    if F.min() < 0 or F.max() >= len(V):
        bad = int(np.sum((F < 0) | (F >= len(V))))
        raise _fail(path, f"has {_n(bad, 'face index', 'face indices')} pointing to missing vertices "
                    f"(valid range 1..{len(V)})", "re-export the mesh from its source")
    finite = np.isfinite(V).all(axis=1)
    if not finite.all():
        first = int(np.flatnonzero(~finite)[0])
        raise _fail(path, f"has {_n(int((~finite).sum()), 'vertex', 'vertices')} with NaN or infinite "
                    f"coordinates (first: vertex {first + 1})",
                    "remove or repair those vertices in the source model")
    check_coordinate_scale(V, path)
    # 1. weld exactly coincident vertices (first occurrence keeps its relative order)
    advance(0.0, "welding vertices")
    Vz = V + 0.0  # -0.0 -> 0.0
    weld_map, src_index = _weld_map(Vz)   # src_index: file index of each kept vertex
    Vw = Vz[src_index] if len(src_index) < len(Vz) else Vz
    F = weld_map[F]
    rep["vertices_welded"] = int(len(V) - len(Vw))
    V = Vw
    # 2. collapsed faces (repeated vertex) and zero-area faces
    advance(0.1, "dropping degenerate faces")
    collapsed = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    used = _referenced(F, len(V))
    diag = float(np.linalg.norm(V[used].max(axis=0) - V[used].min(axis=0)))
    zero = ~collapsed & _zero_area(V, F, ZERO_AREA_REL * diag * diag)
    rep["collapsed_faces_dropped"] = int(collapsed.sum())
    rep["zero_area_faces_dropped"] = int(zero.sum())
    if collapsed.any() or zero.any():
        F = F[~(collapsed | zero)]
    # 3. duplicate faces (same three vertices, either orientation): keep the first
    advance(0.2, "dropping duplicate faces")
    keep = _first_of_each_face(F)
    rep["duplicate_faces_dropped"] = int(len(F) - len(keep))
    if len(keep) < len(F):
        F = F[keep]
    if len(F) == 0:
        raise _fail(path, "has no faces with nonzero area", "export a mesh with a real surface")
    # 4. unreferenced vertices
    used = _referenced(F, len(V))
    rep["unreferenced_vertices_dropped"] = int(len(V) - len(used))
    if len(used) < len(V):
        remap = np.full(len(V), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        V = V[used]
        F = remap[F]
        src_index = src_index[used]
    # 5. topology checks and orientation
    V, F = validate_mesh(V, F, path, rep, src_index=src_index, progress=_scaled_progress(advance, 0.3, 1.0))
    rep["n_vertices"] = int(len(V))
    rep["n_faces"] = int(len(F))
    return V, F, rep


def _zero_area(V: np.ndarray, F: np.ndarray, threshold: float) -> np.ndarray:
    """``(m,) bool``: ``face_areas(V, F) <= threshold``. Twice the area squared, from one cross product
    per face, decides every face clear of the threshold (it is within 1e-14 of the exact value);
    only the faces within a factor ``1 + 1e-6`` of it get :func:`~pipeline.geometry.core.quantities.face_areas`."""
    A = V[F[:, 0]]
    u, w = V[F[:, 1]] - A, V[F[:, 2]] - A
    del A
    n0 = u[:, 1] * w[:, 2] - u[:, 2] * w[:, 1]
    n1 = u[:, 2] * w[:, 0] - u[:, 0] * w[:, 2]
    n2 = u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]
    near = np.flatnonzero(n0 * n0 + n1 * n1 + n2 * n2 <= 4.0 * threshold * threshold * (1 + 1e-6))
    zero = np.zeros(len(F), dtype=bool)
    zero[near] = _q.face_areas(V, F[near]) <= threshold
    return zero


def _referenced(F: np.ndarray, n: int) -> np.ndarray:
    """The vertices (of ``n``) that faces ``F`` use, ascending (``np.unique(F)``, by counting)."""
    return np.flatnonzero(np.bincount(F.ravel(), minlength=n))


_MIX = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9], dtype=np.uint64)


def _weld_map(Vz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(weld_map (n,), kept (k,))`` for positions ``Vz (n,3)`` without -0.0 or NaN: ``kept`` the first
    vertex of each set of equal positions, ascending, and ``weld_map`` the index into ``kept`` of
    every vertex's set, as ``np.unique(Vz, axis=0, return_index=True, return_inverse=True)`` ranked
    by first occurrence gives them. Rows are grouped by sorting a 64-bit mix of their bits (a file
    with no repeated position costs one sort); equal mixes of different rows fall back to sorting
    the rows themselves."""
    n = len(Vz)
    bits = np.ascontiguousarray(Vz).view(np.uint64).reshape(n, 3)
    mix = (bits[:, 0] * _MIX[0]) ^ (bits[:, 1] * _MIX[1]) ^ (bits[:, 2] * _MIX[2])
    order = np.argsort(mix)
    sorted_mix = mix[order]
    same_mix = sorted_mix[1:] == sorted_mix[:-1]
    if not same_mix.any():
        every = np.arange(n, dtype=np.int64)
        return every, every
    rows = bits[order]
    same = np.all(rows[1:] == rows[:-1], axis=1)
    if np.any(same_mix & ~same):                  # a collision of the mix: sort the rows
        order = np.lexsort((bits[:, 2], bits[:, 1], bits[:, 0]))
        rows = bits[order]
        same = np.all(rows[1:] == rows[:-1], axis=1)
    start = np.flatnonzero(np.concatenate([[True], ~same]))
    group = np.cumsum(np.concatenate([[True], ~same])) - 1
    first = np.minimum.reduceat(order, start)    # first occurrence of each position
    rank = np.empty(len(first), dtype=np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    weld_map = np.empty(n, dtype=np.int64)
    weld_map[order] = rank[group]
    return weld_map, np.sort(first)


def _first_of_each_face(F: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the first face of every set of faces with the same three vertices, in
    any order (``np.unique(np.sort(F, axis=1), axis=0, return_index=True)[1]`` sorted): a mesh in which
    no two faces share a 64-bit mix of their sorted vertices costs one sort; otherwise the sorted
    triples are sorted."""
    if len(F) == 0:
        return np.zeros(0, dtype=np.int64)
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    lo, hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    mid = a + b + c - lo - hi
    mix = np.sort((lo.view(np.uint64) * _MIX[0]) ^ (mid.view(np.uint64) * _MIX[1]) ^ (hi.view(np.uint64) * _MIX[2]))
    if not np.any(mix[1:] == mix[:-1]):           # no two faces share their vertices
        return np.arange(len(F), dtype=np.int64)
    order = np.lexsort((hi, mid, lo))             # stable: the first face of each set comes first
    t = np.stack([lo[order], mid[order], hi[order]], axis=1)
    first = np.concatenate([[True], np.any(t[1:] != t[:-1], axis=1)])
    return np.sort(order[first])


def check_coordinate_scale(V: np.ndarray, path="<arrays>") -> None:
    """Refuse coordinates at scales where double precision geometry breaks down: a bounding-box
    diagonal outside [MIN_DIAGONAL, MAX_DIAGONAL] (squared lengths, areas and quadrics under- or
    overflow) or a model further from the origin than MAX_OFFSET_RATIO diagonals (its digits are
    spent on the offset). The message says how to rescale or recentre."""
    lo, hi = V.min(axis=0), V.max(axis=0)
    ext = hi - lo
    big = float(np.abs(ext).max())
    diag = big * float(np.linalg.norm(ext / big)) if big > 0 else 0.0   # no over/underflow on the way
    offset = float(np.abs(lo / 2 + hi / 2).max())
    if not np.isfinite(diag) or diag > MAX_DIAGONAL:
        raise _fail(path, f"has coordinates up to {float(np.abs(V).max()):.3g}, a model {diag:.3g} units across",
                    f"rescale it (devfab works with sizes up to {MAX_DIAGONAL:.0e}; millimetres or metres are fine)")
    if diag == 0:
        raise _fail(path, "has all its vertices at one point", "export the real surface")
    if diag < MIN_DIAGONAL:
        raise _fail(path, f"is only {diag:.3g} units across", f"rescale it to at least {MIN_DIAGONAL:.0e} units "
                    "(millimetres or metres are fine)")
    if offset > MAX_OFFSET_RATIO * diag:
        raise _fail(path, f"lies {offset:.3g} units from the origin but is only {diag:.3g} across, so its "
                    "coordinates have too few digits left for its shape", "move it near the origin first")


def validate_mesh(
    V, F, path="<arrays>", rep: dict | None = None, src_index: np.ndarray | None = None, progress=None
) -> tuple[np.ndarray, np.ndarray]:
    """Reject non-manifold edges and non-orientable input, split bowtie vertices (one vertex per
    fan of faces, ``bowtie_vertices_split``); return ``(V, F)``: the vertices (the input's, followed by
    the copies the splits made) and consistently and outward oriented faces (new arrays), and record
    the repairs in ``rep``.  Called by :func:`clean_mesh`.
    ``src_index`` maps vertices to their (0-based) index in the file, for error messages, which
    print 1-based file indices; ``progress(fraction done, what)`` is called before each check."""
    advance = progress or _no_progress
    advance(0.0, "finding edges")
    rep = {} if rep is None else rep
    n = len(V)
    src = np.arange(n) if src_index is None else np.asarray(src_index)
    edges = _mesh.unique_edges(F)                 # computed once, shared by the checks below
    bad_e = _mesh.nonmanifold_edges(F, edges)
    if len(bad_e):
        E, _ = edges
        a, b = src[E[bad_e[0]]] + 1
        raise _fail(path, f"has {_n(len(bad_e), 'non-manifold edge')} shared by more than two faces "
                    f"(first: between vertices {a} and {b})",
                    "remove the extra faces (fins or internal walls) so every edge has at most "
                    "two faces")
    advance(0.3, "orienting faces")
    Fo, orientable = _mesh.orient_consistently(F)
    if not orientable:
        raise _fail(path, "is a non-orientable surface (like a Möbius strip), so no consistent "
                    "outward side exists", "cut it into orientable pieces or use a different "
                    "model")
    flipped = np.any(Fo != F, axis=1)
    # flipping faces keeps the edges; it changes which corner sees which edge
    edges_o = edges if not flipped.any() else _mesh.unique_edges(Fo)
    advance(0.4, "checking vertices")
    # bowtie vertices (surfaces touching at one point, often made by welding step 1) get a vertex per fan
    bad_v = _mesh.nonmanifold_vertices(Fo, n, edges_o)
    rep["bowtie_vertices_split"] = int(len(bad_v))
    if len(bad_v):
        Fo, source = _mesh.split_nonmanifold_vertices(Fo, n)
        V = V[source]
        n = len(V)
        edges_o = _mesh.unique_edges(Fo)
    advance(0.5, "finding parts")
    components = _mesh.connected_components(Fo, n)
    Fc = Fo
    Fo, flipped_c = _mesh.orient_outward(V, Fc, components=components, edges=edges_o)
    rep["faces_flipped"] = int(np.sum(flipped != np.any(Fo != Fc, axis=1)))
    rep["components_flipped_outward"] = int(len(flipped_c))
    if len(flipped_c):
        edges_o = _mesh.unique_edges(Fo)
    count = components[0]
    if count > MAX_COMPONENTS:
        raise _fail(path, f"has {count} separate parts (a triangle soup?), more than the {MAX_COMPONENTS} devfab "
                    "works on", "weld it in a mesh editor (merge vertices by distance) or remove the small parts")
    rep["components"] = int(count)
    loops = _mesh.boundary_loop_count(Fo, n, components, edges_o)
    rep["boundary_loops"] = int(loops.sum())
    # genus per component from chi = 2 - 2g - b (as topology.genus, without finding the loops again)
    rep["genus"] = int(((2 - _mesh.euler_characteristic(Fo, n, components, edges_o) - loops) // 2).sum())
    advance(1.0, "checked")
    return V, Fo


def read_mesh(path, progress=None) -> LoadedMesh:
    """Read, clean and validate a triangle mesh file.

    Formats: OBJ (own geometry-only parser: ``v``/``f`` records; UVs and normals ignored, so
    texture seams never split vertices; polygons triangulated without folds), PLY, STL, OFF (trimesh,
    ``process=False``, order kept).  Steps, each counted in ``report``:

    1. weld exactly coincident vertices (``vertices_welded``; needed for STL);
    2. drop faces with a repeated vertex (``collapsed_faces_dropped``) and zero-area faces,
       area ≤ 1e-14·diag² (``zero_area_faces_dropped``);
    3. drop duplicate faces, same vertices in any order (``duplicate_faces_dropped``);
    4. drop unreferenced vertices (``unreferenced_vertices_dropped``);
    5. reject non-manifold edges, make orientation consistent (reject non-orientable), split bowtie
       vertices, where surfaces touch at one point, into one vertex per fan of faces
       (``bowtie_vertices_split``; welding in step 1 makes them where separate parts share a corner),
       flip closed components with negative volume outward (``faces_flipped``,
       ``components_flipped_outward``);
    6. ``components`` (several are allowed), ``boundary_loops``, ``genus`` (summed over the
       components), ``n_vertices``, ``n_faces``.

    Raises :class:`MeshInputError` (exit code 3), one sentence with file, problem and fix, for a
    missing/unreadable/unsupported file, a file that is not a mesh or is a point cloud, an
    empty mesh, NaN/inf coordinates, bad indices, non-manifold edges and non-orientable
    surfaces.  Returns a :class:`LoadedMesh` (unpacks to ``V, F, report``).

    ``progress(fraction done, what)``, if given, is called as the work goes on (reading is about
    the first 40 %, cleaning the rest), for a progress bar.
    """
    path = Path(path)
    V, F, info = read_raw(path, _scaled_progress(progress, 0.0, 0.4))
    V, F, rep = clean_mesh(V, F, path, _scaled_progress(progress, 0.4, 1.0))
    report = {"path": str(path), **info, **rep}
    V.setflags(write=False)
    F.setflags(write=False)
    return LoadedMesh(V, F, report)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------


def _field_array(name, a, count, where):
    a = np.asarray(a)
    if a.shape != (count,):
        raise ValueError(f"{where} field {name!r} must have shape ({count},), got {a.shape}")
    if a.dtype == np.bool_:
        return a.astype(np.uint8)
    if np.issubdtype(a.dtype, np.integer):
        return a.astype(np.int32)
    return a.astype(np.float64)


def write_mesh(
    path,
    V,
    F,
    vertex_fields: Mapping[str, np.ndarray] | None = None,
    face_fields: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Write a triangle mesh; the bytes depend only on the arrays (no timestamps).

    * ``.ply``: binary little-endian, ``double x, y, z`` (lossless), ``int`` vertex indices and
      optional scalar per-vertex / per-face fields (float → ``double``, int → ``int``, bool →
      ``uchar``), readable by trimesh, MeshLab, Blender.
    * ``.obj``: ASCII ``v``/``f`` records with 17 significant digits (round-trip exact); fields
      are not stored.

    The file is written to a temporary name and renamed into place.  Returns the path.
    """
    path = Path(path)
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    ext = path.suffix.lower()
    if ext == ".ply":
        data = _ply_bytes(V, F, vertex_fields or {}, face_fields or {})
    elif ext == ".obj":
        data = _obj_bytes(V, F)
    else:
        raise ValueError(f"write_mesh supports .ply and .obj, got {path.suffix!r}")
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def _ply_bytes(V, F, vfields, ffields) -> bytes:
    n, m = len(V), len(F)
    vf = {k: _field_array(k, a, n, "vertex") for k, a in vfields.items()}
    ff = {k: _field_array(k, a, m, "face") for k, a in ffields.items()}
    for k in list(vf) + list(ff):
        if not k.isidentifier():
            raise ValueError(f"field name {k!r} must be an identifier")
    tname = {np.dtype("float64"): ("double", "<f8"), np.dtype("int32"): ("int", "<i4"),
             np.dtype("uint8"): ("uchar", "u1")}
    head = ["ply", "format binary_little_endian 1.0", "comment written by devfab",
            f"element vertex {n}", "property double x", "property double y", "property double z"]
    vdt = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    for k, a in vf.items():
        t, d = tname[a.dtype]
        head.append(f"property {t} {k}")
        vdt.append((k, d))
    head += [f"element face {m}", "property list uchar int vertex_indices"]
    fdt = [("nv", "u1"), ("idx", "<i4", (3,))]
    for k, a in ff.items():
        t, d = tname[a.dtype]
        head.append(f"property {t} {k}")
        fdt.append((k, d))
    head.append("end_header")
    vrec = np.zeros(n, dtype=vdt)
    vrec["x"], vrec["y"], vrec["z"] = V[:, 0], V[:, 1], V[:, 2]
    for k, a in vf.items():
        vrec[k] = a
    frec = np.zeros(m, dtype=fdt)
    frec["nv"] = 3
    frec["idx"] = F.astype(np.int32)
    for k, a in ff.items():
        frec[k] = a
    return ("\n".join(head) + "\n").encode("ascii") + vrec.tobytes() + frec.tobytes()


def _obj_bytes(V, F) -> bytes:
    lines = ["# written by devfab"]
    lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"f {a} {b} {c}" for a, b, c in (F + 1).tolist()]
    return ("\n".join(lines) + "\n").encode("ascii")
