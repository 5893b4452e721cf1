"""The per-line OBJ reader devfab had before the vectorised one (``pipeline.obj_reader``), kept as the
oracle the tests compare it with: same V, F, report and error messages on every file."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.io import polygon_triangles
from pipeline.errors import MeshInputError


def _fail(path, problem: str, fix: str) -> MeshInputError:
    return MeshInputError(f"Input mesh '{path}' {problem}; {fix}.")


def _triangulate(polys: list[list[int]], V: np.ndarray) -> tuple[np.ndarray, int]:
    """Triangles of the faces (:func:`polygon_triangles` for those with more than three sides);
    returns ``(F, number of polygons with more than 3 sides)``."""
    if all(len(p) == 3 for p in polys):
        return np.asarray(polys, dtype=np.int64).reshape(-1, 3), 0
    tris: list[np.ndarray] = []
    npoly = 0
    for p in polys:
        if len(p) == 3:
            tris.append(np.asarray([p], dtype=np.int64))
        else:
            npoly += 1
            idx = np.asarray(p, dtype=np.int64)
            ok = (idx >= 0) & (idx < len(V))
            local = polygon_triangles(V[idx]) if ok.all() else np.stack(
                [np.zeros(len(p) - 2, np.int64), np.arange(1, len(p) - 1), np.arange(2, len(p))], axis=1)
            tris.append(idx[local])
    F = np.concatenate(tris).reshape(-1, 3) if tris else np.zeros((0, 3), np.int64)
    return F, npoly


def read_obj_reference(path: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """Geometry-only OBJ parser: ``v`` and ``f`` records; ``vt``/``vn``/groups/materials are
    ignored, so texture seams never split vertices.  Handles ``v/vt/vn`` index forms, negative
    (relative) indices, polygons (convex ones fanned, others ear-clipped: no folded triangles) and
    ``\\`` line continuations. Index 0, and a relative index reaching before the first vertex, are
    errors naming the line."""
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
            if any(i == 0 or i < -nv for i in idx):
                bad = next(i for i in idx if i == 0 or i < -nv)
                raise _fail(path, f"has face index {bad} on line {lineno} (OBJ counts vertices from 1; "
                            f"{nv} are defined before that line)", "fix or remove that line")
            idx = [i - 1 if i > 0 else nv + i for i in idx]
            if len(idx) >= 3:
                polys.append(idx)
            else:
                bad_lines += 1
    V = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    F, npoly = _triangulate(polys, V)
    return V, F, {"polygons_triangulated": npoly, "short_faces_ignored": bad_lines}




def clean_reference(V, F, path="<arrays>"):
    """Steps 1-4 of ``clean_mesh`` as they were written with ``np.unique`` (weld, drop collapsed and
    zero-area faces, drop duplicate faces, drop unreferenced vertices), then ``validate_mesh``."""
    from pipeline.geometry.core import quantities as Q
    from pipeline.io import ZERO_AREA_REL, validate_mesh

    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    rep = {"vertices_in": len(V), "faces_in": len(F)}
    Vz = V + 0.0
    _, first_idx, inverse = np.unique(Vz, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first_idx, kind="stable")
    rank = np.empty(len(order), dtype=np.int64)
    rank[order] = np.arange(len(order))
    src_index = np.sort(first_idx)
    F = rank[inverse.ravel()][F]
    rep["vertices_welded"] = int(len(V) - len(src_index))
    V = Vz[src_index]
    collapsed = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    used = np.unique(F)
    diag = float(np.linalg.norm(V[used].max(axis=0) - V[used].min(axis=0)))
    zero = ~collapsed & (Q.face_areas(V, F) <= ZERO_AREA_REL * diag * diag)
    rep["collapsed_faces_dropped"] = int(collapsed.sum())
    rep["zero_area_faces_dropped"] = int(zero.sum())
    F = F[~(collapsed | zero)]
    _, keep = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    keep = np.sort(keep)
    rep["duplicate_faces_dropped"] = int(len(F) - len(keep))
    F = F[keep]
    used = np.unique(F)
    remap = np.full(len(V), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    rep["unreferenced_vertices_dropped"] = int(len(V) - len(used))
    V, F, src_index = V[used], remap[F], src_index[used]
    V, F = validate_mesh(V, F, path, rep, src_index=src_index)
    rep["n_vertices"] = int(len(V))
    rep["n_faces"] = int(len(F))
    return V, F, rep
