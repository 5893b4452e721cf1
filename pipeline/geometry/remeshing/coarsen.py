"""Coarsening to a clean, well-shaped coarse mesh: the geometry of the coarsen stage.

Quadric decimation to the target (:mod:`.decimation`), isotropic remeshing projected onto the
input (:mod:`.isotropic`) with a few error-driven passes that refine the sizing field where the
coarse surface is too far from the input, sliver clean-up (:mod:`.slivers`), and a check that
genus, boundary loops and components are those of the input.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import face_areas
from pipeline.geometry.core.report import mesh_report
from pipeline.geometry.core.topology import topology_signature
from pipeline.geometry.remeshing.decimation import decimate_quadric
from pipeline.geometry.remeshing.edits import drop_unreferenced, edge_topology
from pipeline.geometry.remeshing.isotropic import SizingField, edge_length_for_face_count, isotropic_remesh
from pipeline.geometry.remeshing.relaxation import ReferenceSurface, boundary_corners
from pipeline.geometry.remeshing.slivers import clean_slivers

__all__ = ["coarsen_mesh"]


def coarsen_mesh(V, F, target_faces=None, target_edge_length=None, iterations: int = 8, rng_seed: int = 0,
                 error_tolerance: float = 0.006, refine_passes: int = 3, sliver_angle: float = 21.0):
    """Coarsen a triangle mesh to about ``target_faces`` faces (or edge length ``target_edge_length``).

    1. quadric decimation to the target (:func:`decimate_quadric`: verified, boundary-safe);
    2. isotropic remeshing (:func:`isotropic_remesh`) at ``L = sqrt(4A / (√3 N))`` (A = area,
       N = target faces: an equilateral mesh with edge L has ``≈ 4A / (√3 L²)`` faces), projected
       onto the input surface; collapses/flips never move the surface by more than
       ``max(error_tolerance · diag, 0.2 L)``;
    3. up to ``refine_passes`` error-driven passes: where input vertices are farther than
       ``error_tolerance · diag`` (bounding-box diagonal) from the result, the sizing field is
       refined (:class:`SizingField`) and globally rescaled so that the predicted face count stays
       on target; refinement stops when it would coarsen the rest by more than 30 %. Then up to
       three rescaling passes bring the face count within 5 % of the target (the count has priority
       over the error goal). Of the results within 5 % of the target count, the one with the
       smallest error is kept (the passes are not monotone);
    4. sliver clean-up (:func:`clean_slivers`, angles below ``sliver_angle`` = 21° by default,
       a margin over the 20° quality goal).

    ``target_edge_length`` (if given) overrides ``target_faces``; ``iterations=0`` means decimation
    and clean-up only. A mesh that already has ``<= target_faces`` faces is only cleaned of
    degenerate slivers (angles below 1°, by flips/collapses) and is otherwise returned unchanged —
    never refined.
    Deterministic: no randomness is used (``rng_seed`` is only recorded, for interface stability),
    all tie-breaks are by index, so the same input gives byte-identical output. The result has the
    same boundary loop count, component count and genus as the input and is manifold and
    consistently oriented; this is verified and a ``RuntimeError`` is raised otherwise.
    Returns ``(V, F, info)`` with the method used, the final edge length and a quality report.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    sig_in = topology_signature(F, len(V))
    if not sig_in[0]:
        raise ValueError("coarsen_mesh needs a manifold input mesh")
    area = float(face_areas(V, F).sum())
    if target_faces is None and target_edge_length is None:
        raise ValueError("give target_faces or target_edge_length")
    if target_edge_length is not None:  # an edge length overrides a face count
        target_faces = max(4, int(round(4.0 * area / (math.sqrt(3.0) * float(target_edge_length) ** 2))))
    L = float(target_edge_length) if target_edge_length is not None else edge_length_for_face_count(area, target_faces)
    info = {"faces_in": int(len(F)), "target_faces": int(target_faces), "target_edge_length": L,
            "rng_seed": int(rng_seed)}
    if len(F) <= target_faces:
        Vc, Fc = clean_slivers(V, F, min_angle_deg=1.0, rounds=2)
        Vc, Fc, _ = drop_unreferenced(Vc, Fc)
        info.update(method="clean_only")
    else:
        Vd, Fd, method = decimate_quadric(V, F, target_faces, return_method=True)
        info["decimation"] = method
        corners = V[boundary_corners(V, F, L, 50.0)]
        ref = ReferenceSurface(V, F)
        size = SizingField(L)
        diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
        tol = error_tolerance * diag
        # bound on the surface change of one collapse/flip: the error goal, but never so tight that
        # the target face count cannot be reached (chord errors grow with L)
        op_tol = max(tol, 0.2 * L)
        Vc, Fc = isotropic_remesh(Vd, Fd, size, iterations=iterations, reference=ref, corners=corners,
                                  max_error=op_tol)
        # error-driven adaptation: refine the sizing field where input vertices are farther than
        # `tol` from the coarse surface, rescale it so that the predicted face count stays on the
        # target, remesh a few more iterations (a fixed, small number of passes)
        ref_c = V[F].mean(axis=1)
        ref_a = face_areas(V, F)

        def predicted(sz):
            return float(np.sum(ref_a * 4.0 / (math.sqrt(3.0) * sz(ref_c) ** 2)))

        passes = 0
        if iterations <= 0:
            refine_passes = 0  # no remeshing requested: decimation + clean-up only
        errs = []
        best = []  # (max error, pass, V, F) of the results whose face count is within 5 %

        def measure(Vx, Fx):
            """Error of the input vertices against the result, and of the result's boundary-edge
            midpoints against the input (a boundary chord cuts across a curved hole)."""
            _, d_, fi_ = MeshDistance(Vx, Fx).query(V)
            Tx = edge_topology(Fx, len(Vx))
            B = Tx.E[Tx.bedge]
            mids = 0.5 * (Vx[B[:, 0]] + Vx[B[:, 1]])
            dm_ = ref.surf.query(mids)[1] if len(B) else np.zeros(0)
            e = max(float(d_.max()), float(dm_.max(initial=0.0)))
            errs.append(e / diag)
            if abs(len(Fx) / target_faces - 1.0) <= 0.05:
                best.append((e, len(best), Vx, Fx))
            return d_, fi_, mids, dm_

        for _ in range(refine_passes):
            d, fi, mids, dm = measure(Vc, Fc)
            hot = np.flatnonzero(d > tol)
            hot_m = np.flatnonzero(dm > tol)
            ratio = len(Fc) / target_faces
            if len(hot) == 0 and len(hot_m) == 0 and abs(ratio - 1.0) <= 0.05:
                break
            calib = len(Fc) / predicted(size)
            if len(hot) or len(hot_m):
                # worst input vertex per coarse face, and the bad boundary chords' midpoints
                o = hot[np.lexsort((hot, -d[hot], fi[hot]))]
                first = np.ones(len(o), dtype=bool)
                first[1:] = fi[o][1:] != fi[o][:-1]
                o = o[first]
                pts = np.concatenate([V[o], mids[hot_m]])
                err = np.concatenate([d[o], dm[hot_m]])
                hs = np.maximum(size(pts) * np.clip(np.sqrt(0.5 * tol / err), 0.25, 0.7), 0.3 * L)
                trial = size.refined(pts, hs)
                trial = trial.scaled(math.sqrt(calib * predicted(trial) / target_faces))
                if trial.L > 1.3 * L:
                    # the error goal is out of reach at this face count: refining further would
                    # coarsen the rest of the mesh too much; keep the current field
                    break
                size = trial
            else:
                size = size.scaled(math.sqrt(calib * predicted(size) / target_faces))
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 2), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        # the face count has priority over the error goal: rescale until within 5 % (a couple of
        # short passes at most)
        for _ in range(3 if iterations > 0 else 0):
            ratio = len(Fc) / target_faces
            if abs(ratio - 1.0) <= 0.05:
                break
            size = size.scaled(math.sqrt(ratio))
            Vc, Fc = isotropic_remesh(Vc, Fc, size, iterations=max(2, iterations // 3), reference=ref,
                                      corners=corners, max_error=op_tol)
            passes += 1
        if passes > len(errs) - 1 or not errs:  # the last remeshed result is not measured yet
            measure(Vc, Fc)
        if best:
            # refinement passes are not monotone: keep the most accurate result on target
            best.sort(key=lambda t: (t[0], t[1]))
            Vc, Fc = best[0][2], best[0][3]
        info["refine_passes"] = passes
        info["error_per_pass"] = ",".join(f"{e:.4f}" for e in errs)
        info["remesh_edge_length"] = size.L
        info["refined_spots"] = int(len(size.points))
        Vc, Fc = clean_slivers(Vc, Fc, min_angle_deg=sliver_angle, max_length=2.0 * size.L, max_error=op_tol,
                               reference=ref)
        info.update(method="decimate+remesh")
    sig_out = topology_signature(Fc, len(Vc))
    if sig_out != sig_in:
        raise RuntimeError(f"coarsening changed the topology: {sig_in} -> {sig_out}")
    rep = mesh_report(Vc, Fc)
    info.update(faces=rep["n_faces"], vertices=rep["n_vertices"] - rep["n_unreferenced_vertices"],
                boundary_loops=rep["boundary_loops"], components=rep["components"],
                genus=sum(c["genus"] for c in rep["per_component"]), min_angle_deg=rep["angles"]["min"],
                share_30_90=rep["angles"]["share_30_90"])
    return Vc, Fc, info
