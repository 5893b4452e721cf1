"""Sliver clean-up after remeshing: Delaunay flips, guarded collapses and a guarded relaxation
of the faces with a corner angle below a threshold; never refines, and leaves a mesh without
slivers untouched.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.quantities import corner_angles, face_normals_unnormalized
from pipeline.geometry.remeshing.edits import collapse_edges, edge_topology, flip_edges
from pipeline.geometry.remeshing.relaxation import ReferenceSurface, relax_tangential

__all__ = ["clean_slivers"]


def clean_slivers(V, F, min_angle_deg: float = 20.0, rounds: int = 6, max_length=None, max_error=None,
                  reference=None):
    """Remove slivers (faces with an angle below ``min_angle_deg``) locally: Delaunay flips of
    the edges of those faces, then collapses of their shortest edge (never producing a smaller
    angle than the threshold or the faces it replaces, a flipped face, an edge longer than
    ``max_length``, a surface change above ``max_error`` or a topology change), then (with a
    ``reference = (V0, F0)`` surface or :class:`~.relaxation.ReferenceSurface`) a guarded
    tangential relaxation of their vertices, projected back onto the reference. Never splits
    (never refines) and leaves a mesh without slivers untouched. Returns ``(V, F)``."""
    V = np.asarray(V, dtype=np.float64).copy()
    F = np.asarray(F, dtype=np.int64).copy()
    thr = math.radians(min_angle_deg)
    flags = np.zeros(len(V), dtype=np.int8)
    if reference is not None and not isinstance(reference, ReferenceSurface):
        reference = ReferenceSurface(np.asarray(reference[0], float), np.asarray(reference[1], np.int64))
    if max_length is None:
        T = edge_topology(F, len(V))
        max_length = 2.0 * float(np.linalg.norm(V[T.E[:, 0]] - V[T.E[:, 1]], axis=1).max())

    def bad_edges(V_, F_, T_):
        badf = corner_angles(V_, F_).min(axis=1) < thr
        mask = np.zeros(len(T_.E), dtype=bool)
        mask[T_.fe[badf].ravel()] = True
        return mask

    def shortest_of_bad(V_, F_, T_):
        ang_ = corner_angles(V_, F_)
        badf = np.flatnonzero(ang_.min(axis=1) < thr)
        el = np.linalg.norm(V_[T_.E[:, 0]] - V_[T_.E[:, 1]], axis=1)
        mask = np.zeros(len(T_.E), dtype=bool)
        # the two shorter edges of a bad face (all but the one opposite its largest angle): the
        # shortest for needles, either for caps (whose long edge may lie across a crease)
        big = np.argmax(ang_[badf], axis=1)
        for off in (1, 2):
            mask[T_.fe[badf, (big + off) % 3]] = True
        return mask, el

    for _ in range(rounds):
        if not (corner_angles(V, F).min(axis=1) < thr).any():
            break
        F, nf = flip_edges(V, F, mode="delaunay", edge_filter=bad_edges, max_error=max_error,
                           max_dihedral_cos=math.cos(math.radians(40)))
        V, F, flags, nc = collapse_edges(V, F, flags, shortest_of_bad, high=max_length, min_angle_new=thr,
                                         rounds=10, normal_cos=0.5, max_error=max_error)
        nm = 0
        if reference is not None:
            V, nm = _smooth_slivers(V, F, thr, reference)
        if nf == 0 and nc == 0 and nm == 0:
            break
    return V, F


def _smooth_slivers(V, F, thr, ref, tries=6):
    """Tangential relaxation (+ projection onto ``ref``) of the vertices of faces with an angle
    below ``thr``; a vertex keeps its move only if no face around it flips or ends with a smaller
    angle than ``min(thr, before)``. Returns ``(V, number of vertices moved)``."""
    T = edge_topology(F, len(V))
    amin = corner_angles(V, F).min(axis=1)
    bad = amin < thr
    if not bad.any():
        return V, 0
    flags = np.zeros(len(V), dtype=np.int8)
    cand = np.zeros(len(V), dtype=bool)
    cand[F[bad].ravel()] = True
    Vr = ref.project(relax_tangential(V, F, flags, T), T.bvert, flags)
    Vn = V.copy()
    Vn[cand] = Vr[cand]
    n_old = face_normals_unnormalized(V, F)
    moved = cand.copy()
    for _ in range(tries):
        n_new = face_normals_unnormalized(Vn, F)
        a_new = corner_angles(Vn, F).min(axis=1)
        worse = (np.einsum("ij,ij->i", n_old, n_new) <= 0.5 * np.linalg.norm(n_old, axis=1) * np.linalg.norm(n_new, axis=1)) | (
            a_new < np.minimum(thr, amin) - 1e-12)
        worse &= moved[F].any(axis=1)
        if not worse.any():
            break
        back = np.unique(F[worse].ravel())
        back = back[moved[back]]
        Vn[back] = V[back]
        moved[back] = False
    else:
        moved[:] = False
        Vn = V.copy()
    return Vn, int(moved.sum())
