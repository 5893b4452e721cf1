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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from pipeline.errors import MeshInputError
from pipeline.geometry.core import topology as _mesh
from pipeline.geometry.core.mesh import Mesh
from pipeline.geometry.core import quantities as _q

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


def _triangulate(polys: list[list[int]]) -> tuple[np.ndarray, int]:
    """Fan-triangulate polygons; returns ``(F, number of polygons with more than 3 sides)``."""
    if all(len(p) == 3 for p in polys):
        return np.asarray(polys, dtype=np.int64).reshape(-1, 3), 0
    tris: list[tuple[int, int, int]] = []
    npoly = 0
    for p in polys:
        if len(p) == 3:
            tris.append((p[0], p[1], p[2]))
        elif len(p) > 3:
            npoly += 1
            for k in range(1, len(p) - 1):
                tris.append((p[0], p[k], p[k + 1]))
    F = np.asarray(tris, dtype=np.int64).reshape(-1, 3)
    return F, npoly


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Geometry-only OBJ parser: ``v`` and ``f`` records; ``vt``/``vn``/groups/materials are
    ignored, so texture seams never split vertices.  Handles ``v/vt/vn`` index forms, negative
    (relative) indices, polygons (fan-triangulated) and ``\\`` line continuations."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:  # pragma: no cover - checked before
        raise _fail(path, f"cannot be read ({err.strerror})", "check the path and permissions")
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")
    verts: list[list[float]] = []
    polys: list[list[int]] = []
    bad_lines = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        tok = line.split("#", 1)[0].split()
        if not tok:
            continue
        kind = tok[0]
        if kind == "v":
            try:
                verts.append([float(x) for x in tok[1:4]])
            except ValueError:
                raise _fail(
                    path,
                    f"has an unreadable vertex on line {lineno}",
                    "fix or remove that line",
                ) from None
            if len(verts[-1]) != 3:
                raise _fail(
                    path, f"has a vertex with fewer than 3 coordinates on line {lineno}",
                    "fix or remove that line",
                )
        elif kind == "f":
            try:
                idx = [int(t.split("/")[0]) for t in tok[1:]]
            except ValueError:
                raise _fail(
                    path, f"has an unreadable face on line {lineno}", "fix or remove that line"
                ) from None
            nv = len(verts)
            idx = [i - 1 if i > 0 else nv + i for i in idx]
            if len(idx) >= 3:
                polys.append(idx)
            else:
                bad_lines += 1
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    F, npoly = _triangulate(polys)
    return V, F, {"polygons_triangulated": npoly, "short_faces_ignored": bad_lines}


def _read_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    import trimesh

    try:
        loaded = trimesh.load(str(path), process=False, maintain_order=True, skip_materials=True)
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


def read_raw(path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Read vertex positions and triangles as stored (no cleaning); raises
    :class:`MeshInputError` for a missing / unreadable / unsupported / unparsable file."""
    path = Path(path)
    if not path.exists():
        raise _fail(path, "does not exist", "check the path (it is resolved relative to the "
                    "current directory)")
    if path.is_dir():
        raise _fail(path, "is a directory, not a file", "pass the path of an OBJ, PLY, STL or "
                    "OFF file")
    if not os.access(path, os.R_OK):
        raise _fail(path, "is not readable", "check the file permissions")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_FORMATS:
        raise _fail(path, f"has unsupported format '{ext or '(none)'}'",
                    "convert it to OBJ, PLY, STL or OFF")
    if path.stat().st_size == 0:
        raise _fail(path, "is an empty file", "export the mesh again")
    if ext == ".obj":
        V, F, info = _read_obj(path)
    else:
        V, F, info = _read_trimesh(path)
    info = {"format": ext[1:], **info}
    return V, F, info


def clean_mesh(V, F, path="<arrays>") -> tuple[np.ndarray, np.ndarray, dict]:
    """Validate and repair raw arrays; see :func:`read_mesh` for the steps.  ``path`` is only
    used in error messages."""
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
    # 1. weld exactly coincident vertices (first occurrence keeps its relative order)
    Vz = V + 0.0  # -0.0 -> 0.0
    _, first_idx, inverse = np.unique(Vz, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(first_idx, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    weld_map = rank[inverse]
    src_index = np.sort(first_idx)  # file index of each kept vertex
    Vw = Vz[src_index]
    F = weld_map[F]
    rep["vertices_welded"] = int(len(V) - len(Vw))
    V = Vw
    # 2. collapsed faces (repeated vertex) and zero-area faces
    collapsed = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    used = np.unique(F)
    diag = float(np.linalg.norm(V[used].max(axis=0) - V[used].min(axis=0)))
    area = _q.face_areas(V, F)
    zero = ~collapsed & (area <= ZERO_AREA_REL * diag * diag)
    rep["collapsed_faces_dropped"] = int(collapsed.sum())
    rep["zero_area_faces_dropped"] = int(zero.sum())
    F = F[~(collapsed | zero)]
    # 3. duplicate faces (same three vertices, either orientation): keep the first
    if len(F):
        key = np.sort(F, axis=1)
        _, keep = np.unique(key, axis=0, return_index=True)
        keep = np.sort(keep)
        rep["duplicate_faces_dropped"] = int(len(F) - len(keep))
        F = F[keep]
    else:
        rep["duplicate_faces_dropped"] = 0
    if len(F) == 0:
        raise _fail(path, "has no faces with nonzero area", "export a mesh with a real surface")
    # 4. unreferenced vertices
    used = np.unique(F)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    rep["unreferenced_vertices_dropped"] = int(len(V) - len(used))
    V = V[used]
    F = remap[F]
    src_index = src_index[used]
    # 5. topology checks and orientation
    F = validate_mesh(V, F, path, rep, src_index=src_index)
    rep["n_vertices"] = int(len(V))
    rep["n_faces"] = int(len(F))
    return V, F, rep


def validate_mesh(
    V, F, path="<arrays>", rep: dict | None = None, src_index: np.ndarray | None = None
) -> np.ndarray:
    """Reject non-manifold / non-orientable input; return consistently and outward oriented
    faces (a new array) and record the repairs in ``rep``.  Called by :func:`clean_mesh`.
    ``src_index`` maps vertices to their (0-based) index in the file, for error messages, which
    print 1-based file indices."""
    rep = {} if rep is None else rep
    n = len(V)
    src = np.arange(n) if src_index is None else np.asarray(src_index)
    bad_e = _mesh.nonmanifold_edges(F)
    if len(bad_e):
        E, _ = _mesh.unique_edges(F)
        a, b = src[E[bad_e[0]]] + 1
        raise _fail(path, f"has {_n(len(bad_e), 'non-manifold edge')} shared by more than two faces "
                    f"(first: between vertices {a} and {b})",
                    "remove the extra faces (fins or internal walls) so every edge has at most "
                    "two faces")
    Fo, orientable = _mesh.orient_consistently(F)
    if not orientable:
        raise _fail(path, "is a non-orientable surface (like a Möbius strip), so no consistent "
                    "outward side exists", "cut it into orientable pieces or use a different "
                    "model")
    Fo, flipped_c = _mesh.orient_outward(V, Fo)
    rep["faces_flipped"] = int(np.sum(np.any(Fo != F, axis=1)))
    rep["components_flipped_outward"] = int(len(flipped_c))
    bad_v = _mesh.nonmanifold_vertices(Fo, n)
    if len(bad_v):
        raise _fail(path, f"has {_n(len(bad_v), 'non-manifold vertex', 'non-manifold vertices')}"
                    f" where separate sheets touch in a single point (first: vertex "
                    f"{src[bad_v[0]] + 1} of the file)",
                    "split those vertices or remove one of the touching parts")
    count, _, _ = _mesh.connected_components(Fo, n)
    rep["components"] = int(count)
    return Fo


def read_mesh(path) -> LoadedMesh:
    """Read, clean and validate a triangle mesh file.

    Formats: OBJ (own geometry-only parser: ``v``/``f`` records; UVs and normals ignored, so
    texture seams never split vertices; polygons fan-triangulated), PLY, STL, OFF (trimesh,
    ``process=False``, order kept).  Steps, each counted in ``report``:

    1. weld exactly coincident vertices (``vertices_welded``; needed for STL);
    2. drop faces with a repeated vertex (``collapsed_faces_dropped``) and zero-area faces,
       area ≤ 1e-14·diag² (``zero_area_faces_dropped``);
    3. drop duplicate faces, same vertices in any order (``duplicate_faces_dropped``);
    4. drop unreferenced vertices (``unreferenced_vertices_dropped``);
    5. reject non-manifold edges, make orientation consistent (reject non-orientable), flip closed
       components with negative volume outward (``faces_flipped``,
       ``components_flipped_outward``), reject bowtie vertices;
    6. ``components`` (several are allowed), ``n_vertices``, ``n_faces``.

    Raises :class:`MeshInputError` (exit code 3), one sentence with file, problem and fix, for a
    missing/unreadable/unsupported file, a file that is not a mesh or is a point cloud, an
    empty mesh, NaN/inf coordinates, bad indices, non-manifold edges or vertices and
    non-orientable surfaces.  Returns a :class:`LoadedMesh` (unpacks to ``V, F, report``).
    """
    path = Path(path)
    V, F, info = read_raw(path)
    V, F, rep = clean_mesh(V, F, path)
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
