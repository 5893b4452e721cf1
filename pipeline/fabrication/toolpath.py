"""A flank-milling (swarf) toolpath along ruled B-spline surfaces: tool positions and local checks.

The cylindrical cutter's axis lies along the ruling; its tip sits on rail A pushed back by the
extension and offset by the tool radius along the tool-side surface normal (:func:`flank_positions`).
Per position the twist, the overcut of a twisted ruling and local gouges (concave curvature radius
across the rulings below the tool radius) are reported.  The check of every position against the
whole model is :mod:`pipeline.fabrication.collision`; the CL program (runs, their order, linking moves
and the CL files) is :mod:`pipeline.fabrication.cl_program`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.fabrication.ruled_surface import RuledPatch, across_curvature, ruling_normals, sample_parameters


@dataclass(frozen=True)
class ToolPositions:
    """Cutter positions along one ruled surface (:func:`flank_positions`), one row per position."""

    tip: np.ndarray            # (N,3) tool tip points
    axis: np.ndarray           # (N,3) unit tool axes (tip -> spindle)
    u: np.ndarray              # (N,) surface parameter of each position
    normal: np.ndarray         # (N,3) unit tool-side surface normal used for the offset
    twist: np.ndarray          # (N,) normal twist along the ruling (rad)
    overcut: np.ndarray        # (N,) r (1 − cos δ_max): depth the cutter cuts past a twisted ruling
    penetration: np.ndarray    # (N,) max (r − distance of the ruling points to the cutter axis)
    curvature: np.ndarray      # (N,) max across-ruling curvature on the tool side (concave > 0)
    local_gouge: np.ndarray    # (N,) bool: concave curvature radius below r
    length: np.ndarray         # (N,) ruling length


def flank_positions(patch: RuledPatch, u: np.ndarray, radius: float, extension: float,
                    side: np.ndarray | float = 1.0, nv: int = 9) -> ToolPositions:
    """Swarf-cutter positions at parameters ``u``: axis along the ruling ``B(u) − A(u)``, tip on rail A
    moved back by ``extension`` along the axis and offset by ``radius`` along the tool-side normal
    (``side · (S_u × S_v)`` bisected between the two rails).  Reports per position the twist, the
    overcut estimate of a twisted ruling ``r (1 − cos δ)`` (δ: largest angle between the tool normal and
    the surface normal along the ruling — the depth of a radius-r circle below a line tilted by δ through
    its tangent point), the penetration of the ruling points into the cutter and the local gouge flag
    (concave curvature across the rulings above ``1/r``)."""
    u = np.asarray(u, float)
    side = np.broadcast_to(np.asarray(side, float), u.shape)
    a, b = patch.rail_a(u), patch.rail_b(u)
    d = b - a
    L = np.linalg.norm(d, axis=1)
    axis = d / np.maximum(L, 1e-300)[:, None]
    v = np.linspace(0.0, 1.0, nv)
    N, ok, n0, n1 = ruling_normals(patch, u, nv)
    N = N * side[:, None, None]
    n = (n0 + n1) * side[:, None]
    n -= np.einsum("ij,ij->i", n, axis)[:, None] * axis
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    cosd = np.clip(np.einsum("ikj,ij->ik", N, n), -1.0, 1.0)
    delta = np.where(ok, np.arccos(cosd), 0.0).max(axis=1)
    tip = a - extension * axis + radius * n
    # ruling points against the cutter axis line
    P = a[:, None, :] + v[None, :, None] * d[:, None, :]
    rel = P - tip[:, None, :]
    perp = rel - np.einsum("ikj,ij->ik", rel, axis)[:, :, None] * axis[:, None, :]
    pen = radius - np.linalg.norm(perp, axis=2)
    kappa = across_curvature(patch, np.repeat(u, nv), np.tile(v, len(u)), np.repeat(side, nv)).reshape(len(u), nv)
    kmax = kappa.max(axis=1)
    return ToolPositions(tip=tip, axis=axis, u=u, normal=n,
                         twist=np.arctan2(np.linalg.norm(np.cross(n0, n1), axis=1), np.einsum("ij,ij->i", n0, n1)),
                         overcut=radius * (1 - np.cos(delta)), penetration=pen.max(axis=1), curvature=kmax,
                         local_gouge=kmax * radius > 1.0, length=L)


@dataclass(frozen=True)
class PatchToolpath:
    """The tool positions of one patch (:func:`patch_toolpath`): the positions, the id of the ruling
    that starts each position's span, the largest angle between the tool axis and the mesh ruling at
    the ruling parameters (rad) and the number of positions on a mesh ruling."""

    positions: ToolPositions
    rulings: np.ndarray
    direction_error: float
    on_ruling: int


def patch_toolpath(patch: RuledPatch, A: np.ndarray, B: np.ndarray, rulings: np.ndarray, per_strip: int,
                   radius: float, extension: float, side: float) -> PatchToolpath:
    """:func:`flank_positions` at ``per_strip`` positions per strip (the first on the mesh ruling
    ``A_i B_i``, ids ``rulings``), with the tool axis' angle to the mesh rulings there,
    ``atan2(|a × r̂|, a · r̂)``."""
    u_pos = sample_parameters(patch.u, per_strip)
    tp = flank_positions(patch, u_pos, radius, extension, side=side)
    on_ruling = np.isin(u_pos, patch.u)
    mesh_dir = (B - A) / np.linalg.norm(B - A, axis=1, keepdims=True)
    ax_at = tp.axis[np.searchsorted(u_pos, patch.u)]
    dir_err = np.arctan2(np.linalg.norm(np.cross(ax_at, mesh_dir), axis=1), np.einsum("ij,ij->i", ax_at, mesh_dir))
    ruling_of = np.searchsorted(patch.u, u_pos, side="right") - 1
    return PatchToolpath(positions=tp, rulings=np.asarray(rulings)[np.minimum(ruling_of, len(rulings) - 1)],
                         direction_error=float(dir_err.max()), on_ruling=int(on_ruling.sum()))


def toolpath_table(paths: list[PatchToolpath], patches: list[int], extension: float) -> dict:
    """The positions of all patches, patch after patch, as columns: ``tip``, ``axis``, ``normal`` (N,3), ``patch``,
    ``ruling``, ``u``, ``twist`` (degrees), ``overcut``, ``pen_rel`` (penetration / ruling length),
    ``curv``, ``local`` (local gouge) and ``length`` (the cutter's length in the cut: ruling + 2
    ``extension``)."""
    cols = {k: [] for k in ("tip", "axis", "normal", "patch", "ruling", "u", "twist", "overcut", "pen_rel", "curv",
                            "local", "length")}
    for path, p in zip(paths, patches):
        tp = path.positions
        cols["tip"].append(tp.tip)
        cols["axis"].append(tp.axis)
        cols["normal"].append(tp.normal)
        cols["patch"].append(np.full(len(tp.u), p))
        cols["ruling"].append(path.rulings)
        cols["u"].append(tp.u)
        cols["twist"].append(np.degrees(tp.twist))
        cols["overcut"].append(tp.overcut)
        cols["pen_rel"].append(tp.penetration / np.maximum(tp.length, 1e-300))
        cols["curv"].append(tp.curvature)
        cols["local"].append(tp.local_gouge)
        cols["length"].append(tp.length + 2 * extension)
    return {k: (np.concatenate(v) if v else np.zeros((0, 3) if k in ("tip", "axis", "normal") else 0))
            for k, v in cols.items()}
