"""Decimation to a face count that keeps the topology.

Quadric error decimation (fast_simplification), accepted only when it keeps the manifold,
orientation, boundary loops, genus and components of the input; where the library damages the
boundary, the same with every hole closed by a tall cone; a boundary-aware fallback by batched
shortest-edge collapses (:mod:`.edits`) when all of that fails. :func:`decimate_to_working_size`
brings a mesh of millions of faces down to a size the coarsening works on, with its border kept.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import face_areas, face_normals_unnormalized
from pipeline.geometry.core.topology import boundary_loops, doubled_faces, orient_consistently, topology_signature
from pipeline.geometry.remeshing.edits import collapse_edges, drop_unreferenced, edge_topology
from pipeline.geometry.remeshing.isotropic import COLLAPSE_BELOW, SPLIT_ABOVE, edge_length_for_face_count
from pipeline.geometry.remeshing.simplify_child import simplify_in_child

__all__ = ["decimate_quadric", "decimate_by_collapse", "decimate_to_working_size"]


def decimate_quadric(V, F, target_faces: int, return_method: bool = False, without_pockets: bool = False):
    """Quadric-error decimation to about ``target_faces`` faces (fast_simplification), verified.

    The output of the library is accepted only if it is manifold, consistently oriented (it is
    re-oriented if needed), keeps the number of boundary loops, components and the genus of the
    input and has no two faces on the same three vertices (the library flattens a small closed part,
    such as a tetrahedron of scan debris, into such a two-face pillow, which the topology counts as
    a sphere). Otherwise (the library freely collapses small boundary loops, e.g. the holes of the
    Stanford bunny), the decimation is repeated with every boundary loop closed by a tall cone
    (the quadrics of the steep cone faces make collapsing a loop expensive; the cones are cut
    off again afterwards), at the target and, if the library then leaves a pinched vertex, at
    1.25–8 × the target (the remesher's collapses reach the target from there). If all of that fails, a
    boundary-aware decimation by batched shortest-edge collapses (:func:`decimate_by_collapse`,
    slower) is used. A closed mesh is retried unguarded at the same larger budgets. With
    ``without_pockets`` the pockets the library leaves on noisy meshes are removed from each result
    before it is checked (:func:`_without_pockets`). Returns
    ``(V, F)``, or ``(V, F, method)`` with ``return_method=True``, ``method`` one of ``"none"``,
    ``"quadric"``, ``"quadric x<factor>"``, ``"quadric_guarded x<factor>"``, ``"collapse"``
    (followed by `` after <Exception>`` if the library raised).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(F) <= target_faces:
        return (V.copy(), F.copy(), "none") if return_method else (V.copy(), F.copy())
    sig_in = topology_signature(F, len(V))
    factors = (1.0, 1.25, 1.6, 2.0, 2.5, 3.2, 4.0, 5.0, 6.5, 8.0)
    if sig_in[2] > 0:  # boundary loops: the plain library once, then guarded
        attempts = [(False, 1.0)] + [(True, f) for f in factors]
    else:
        attempts = [(False, f) for f in factors]
    failure = ""
    for guarded, factor in attempts:
        goal = int(round(target_faces * factor))
        if goal >= len(F):
            break
        try:
            res = _fast_simplify(V, F, goal, guarded)
        except Exception as exc:  # library failure -> next strategy (reported in `method`)
            res = None
            failure = f" after {type(exc).__name__}"
        if res is None:
            continue
        Vd, Fd = _without_pockets(*res) if without_pockets else res
        sig = topology_signature(Fd, len(Vd)) if len(Fd) else None
        if sig is not None and sig[0] and not sig[1]:
            Fd, _ = orient_consistently(Fd)
            sig = topology_signature(Fd, len(Vd))
        if sig is not None and sig == sig_in and doubled_faces(Fd) == 0 and _same_orientation(V, F, Vd, Fd):
            method = f"quadric_guarded x{factor:g}" if guarded else (
                "quadric" if factor == 1.0 else f"quadric x{factor:g}")
            return (Vd, Fd, method) if return_method else (Vd, Fd)
    Vd, Fd = decimate_by_collapse(V, F, target_faces)
    return (Vd, Fd, "collapse" + failure) if return_method else (Vd, Fd)


def decimate_to_working_size(V, F, faces: int, signature, sample: int = 200_000):
    """``(V, F)`` of a dense mesh decimated to about ``faces`` faces (fast_simplification, every border
    vertex kept, the pockets it leaves removed: :func:`_without_pockets`), or None if the result does
    not keep ``signature`` (the input's :func:`topology_signature`) even at twice that size, or faces
    the other way.

    For inputs of millions of faces, before the verified decimation and remeshing of the coarsening:
    the library's cost is set by the input, everything after by this working size. Keeping the
    border keeps its loops as they are (holes cannot close); the orientation is compared on at most
    ``sample`` input faces (each against the nearest working face)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    for goal in (faces, 2 * faces):
        if goal >= len(F):
            return None
        try:
            Vd, Fd = _fast_simplify(V, F, goal, guarded=False, preserve_border=True, isolated=True)
        except Exception:  # library failure: keep the input
            return None
        Vd, Fd = _without_pockets(Vd, Fd)
        if len(Fd) and topology_signature(Fd, len(Vd)) == signature and _faces_agree(V, F, Vd, Fd, sample):
            return Vd, Fd
    return None


def _without_pockets(V, F):
    """``(V, F)`` without the pockets the library leaves on noisy dense meshes: two faces on the same
    three vertices, hanging from one edge of the surface (that edge then has four faces); both go,
    and a vertex only they used."""
    a, b, c = F[:, 0], F[:, 1], F[:, 2]
    lo, hi = np.minimum(np.minimum(a, b), c), np.maximum(np.maximum(a, b), c)
    key = np.stack([lo, a + b + c - lo - hi, hi], axis=1)
    _, inverse, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    single = count[inverse.ravel()] == 1
    if single.all():
        return V, F
    Vd, Fd, _ = drop_unreferenced(V, F[single])
    return Vd, Fd


def _faces_agree(V, F, Vd, Fd, sample: int) -> bool:
    """The decimated mesh faces the way the input does: the unit normals of (at most ``sample``, evenly
    spread) input faces against the area vectors of the nearest decimated faces (by centroid) sum
    to a positive number. The sampled form of :func:`_same_orientation`, for inputs too large to
    search exactly."""
    pick = np.linspace(0, len(F) - 1, min(sample, len(F))).astype(np.int64)
    Fs = F[pick]
    n_in = face_normals_unnormalized(V, Fs)
    n_in /= np.maximum(np.linalg.norm(n_in, axis=1), 1e-300)[:, None]
    _, near = cKDTree(Vd[Fd].mean(axis=1)).query(V[Fs].mean(axis=1))
    return float(np.einsum("ij,ij->", n_in, face_normals_unnormalized(Vd, Fd)[near])) > 0


def decimate_by_collapse(V, F, target_faces):
    """Boundary-aware fallback decimation: batched shortest-edge collapses with a growing length
    threshold until about ``target_faces`` remain. Boundary edges collapse only along the boundary,
    loops of three edges are kept, the link condition keeps the topology."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    flags = np.zeros(len(V), dtype=np.int8)
    area = face_areas(V, F).sum()
    L = edge_length_for_face_count(area, target_faces)
    T = edge_topology(F, len(V))
    l0 = float(np.median(np.linalg.norm(V[T.E[:, 0]] - V[T.E[:, 1]], axis=1)))
    lens = np.geomspace(max(l0, 1e-12) * 1.5, L, num=max(2, int(np.ceil(np.log(max(L / l0, 1.0001)) / np.log(1.6))) + 1))
    for Lk in lens:
        def fn(V_, F_, T_, Lk=Lk):
            el = np.linalg.norm(V_[T_.E[:, 0]] - V_[T_.E[:, 1]], axis=1)
            stop = len(F_) <= target_faces
            return (el < COLLAPSE_BELOW * Lk) & (not stop), el

        V, F, flags, _ = collapse_edges(V, F, flags, fn, high=SPLIT_ABOVE * Lk, rounds=30)
        if len(F) <= target_faces:
            break
    return V, F


def _same_orientation(V, F, Vd, Fd) -> bool:
    """The decimated mesh faces the same way as the input: the area vectors near matching points
    agree (checked on the summed area-weighted normal against the input's, sampled by proximity)."""
    n_in = face_normals_unnormalized(V, F)
    n_out = face_normals_unnormalized(Vd, Fd)
    c_out = Vd[Fd].mean(axis=1)
    _, _, fi = MeshDistance(V, F).query(c_out)
    return float(np.einsum("ij,ij->", n_in[fi] / np.maximum(np.linalg.norm(n_in[fi], axis=1), 1e-300)[:, None],
                           n_out)) > 0


def _fast_simplify(V, F, target_faces, guarded, preserve_border: bool = False, isolated: bool = False):
    """fast_simplification; with ``guarded`` every boundary loop is first closed by a tall cone
    (apex far along the loop's normal) so that the quadrics make collapsing the loop expensive;
    the cones are removed again afterwards (their apex stars are the caps). ``preserve_border``: no
    edge at a border vertex collapses (the library's option). ``isolated``: the library runs in a
    child interpreter (:mod:`.simplify_child`: the same bits, and its working memory is returned)."""
    n = len(V)
    Vw, Fw = V, F
    apex_pos = np.zeros((0, 3))
    if guarded:
        loops = boundary_loops(F)
        if not loops:
            return None
        extra_v, extra_f = [], []
        for j, lp in enumerate(loops):
            P = V[lp]
            c = P.mean(axis=0)
            # loop normal from the polygon area vector (points out of the surface through the hole)
            av = 0.5 * np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)
            per = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1).sum()
            nrm = av / max(np.linalg.norm(av), 1e-300)
            apex = n + j
            extra_v.append(c - nrm * per)
            # boundary half-edges run lp[i] -> lp[i+1] in their faces; the cap must traverse them
            # backwards to be consistently oriented
            extra_f.append(np.stack([np.roll(lp, -1), lp, np.full(len(lp), apex)], 1))
        apex_pos = np.asarray(extra_v)
        Vw = np.concatenate([V, apex_pos])
        Fw = np.concatenate([F] + extra_f)
    ncap = len(Fw) - len(F)
    goal = target_faces + ncap
    if isolated:
        Vd, Fd = simplify_in_child(Vw, Fw, goal, preserve_border)
    else:
        import fast_simplification  # imported when used (~70 ms)

        # the library needs writable C-contiguous arrays (artifacts hold read-only ones); it copies the
        # faces into 32-bit indices itself, so they are handed over as such (half the copy of int64)
        Vw = np.array(Vw, dtype=np.float64, order="C", copy=True)
        Fw = np.array(Fw, dtype=np.int32, order="C", copy=True)
        options = {"preserve_border": True} if preserve_border else {}
        Vd, Fd = fast_simplification.simplify(Vw, Fw, target_reduction=1.0 - goal / len(Fw), **options)
    Vd = np.asarray(Vd, dtype=np.float64)
    Fd = np.asarray(Fd, dtype=np.int64)
    Fd = Fd[(Fd[:, 0] != Fd[:, 1]) & (Fd[:, 1] != Fd[:, 2]) & (Fd[:, 2] != Fd[:, 0])]
    if guarded:
        d, j = cKDTree(Vd).query(apex_pos)
        scale = np.linalg.norm(V.max(0) - V.min(0))
        if np.any(d > 1e-9 * scale) or len(np.unique(j)) != len(j):
            return None
        Fd = Fd[~np.isin(Fd, j).any(axis=1)]
    Vd, Fd, _ = drop_unreferenced(Vd, Fd)
    return Vd, Fd
