"""Ruled B-spline surfaces from PQ-strip patches, STEP/IGES export and a flank-milling toolpath (issue 7).

A patch is an ordered list of rulings ``A[i] -> B[i]`` (i = 0..k-1; the two rails are the curves
through the ``A`` and through the ``B`` end points).  Its surface is

    S(u, v) = (1 − v) A(u) + v B(u),      u ∈ [0, 1],  v ∈ [0, 1],

degree 1 in ``v`` (across = along each ruling) and cubic in ``u`` (along the rails).  Both rails are
interpolated with ONE shared parameter list ``u_i`` (chord length of the mid-curve ``(A_i + B_i)/2``)
and therefore share one knot vector: ``S(u_i, ·)`` is exactly the mesh ruling ``A_i B_i``.  Fitting
each rail on its own parameterisation misplaces the rulings and twists the surface by several degrees.

Everything numerical (evaluation, twist, deviation, curvature, toolpath) is done with numpy / scipy
B-splines that are the same polynomials as the OCC surface built from them (same poles and knots);
OCC (via cadquery's OCP) builds the faces, sews them, checks validity, writes STEP AP214 / IGES in
millimetres and reads the STEP file back.

CL file formats (both written by :func:`write_cl_files`, UNVERIFIED for any specific machine):

* CSV: one row per tool position, ``patch,ruling,u,x,y,z,i,j,k,local_gouge,global_gouge``; ``x,y,z``
  is the tool tip (the end of the cutter axis) in mm, ``i,j,k`` the unit tool axis pointing from the
  tip towards the spindle (along the ruling, from rail A to rail B); the gouge columns are 0/1 flags.
  Lines starting with ``#`` are comments.
* APT-CL: ``PARTNO``, ``UNITS/MM``, ``CUTTER/d``, ``MULTAX/ON``, then per patch a ``RAPID`` and one
  ``GOTO/x,y,z,i,j,k`` per position (same numbers as the CSV), ``FINI``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import BSpline, make_interp_spline

# ---------------------------------------------------------------------------------------------
# rails with one shared parameterisation
# ---------------------------------------------------------------------------------------------


def shared_parameters(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Parameter ``u_i ∈ [0, 1]`` per ruling from the chord length of the mid-curve ``(A_i + B_i)/2``."""
    M = 0.5 * (np.asarray(A, float) + np.asarray(B, float))
    d = np.linalg.norm(np.diff(M, axis=0), axis=1)
    if d.sum() <= 0:  # all mid points equal (e.g. a fan around one point): fall back to rail A + B
        d = np.linalg.norm(np.diff(A, axis=0), axis=1) + np.linalg.norm(np.diff(B, axis=0), axis=1)
    d = np.maximum(d, 1e-12 * max(d.max(), 1e-300))
    u = np.concatenate([[0.0], np.cumsum(d)])
    return u / u[-1]


@dataclass(frozen=True)
class RuledPatch:
    """A ruled B-spline surface: rails ``A(u)``, ``B(u)`` with one knot vector ``t`` and degree ``k``."""

    t: np.ndarray        # full (clamped) knot vector
    degree: int
    poles_a: np.ndarray  # (np, 3)
    poles_b: np.ndarray  # (np, 3)
    u: np.ndarray        # parameters of the mesh rulings
    A: np.ndarray        # mesh ruling end points (rail A), (k,3)
    B: np.ndarray        # (k,3)

    @property
    def rail_a(self) -> BSpline:
        return BSpline(self.t, self.poles_a, self.degree)

    @property
    def rail_b(self) -> BSpline:
        return BSpline(self.t, self.poles_b, self.degree)

    def evaluate(self, u, v) -> np.ndarray:
        """``S(u, v)`` for broadcastable arrays ``u``, ``v``; shape ``broadcast + (3,)``."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        a, b = self.rail_a(u.ravel()), self.rail_b(u.ravel())
        vv = v.ravel()[:, None]
        return ((1 - vv) * a + vv * b).reshape(u.shape + (3,))

    def frames(self, u, v):
        """``(S, S_u, S_v, S_uu, S_uv)`` at broadcast ``u, v`` (flattened, each ``(N,3)``)."""
        u, v = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
        u, v = u.ravel(), v.ravel()[:, None]
        ra, rb = self.rail_a, self.rail_b
        a, b = ra(u), rb(u)
        a1, b1 = ra(u, 1), rb(u, 1)
        if self.degree >= 2:
            a2, b2 = ra(u, 2), rb(u, 2)
        else:
            a2 = b2 = np.zeros_like(a)
        return ((1 - v) * a + v * b, (1 - v) * a1 + v * b1, b - a, (1 - v) * a2 + v * b2, b1 - a1)

    def normals(self, u, v, with_validity: bool = False):
        """Unit normals ``S_u × S_v`` (flattened); with ``with_validity`` also a mask of the points where
        the normal is defined (not at a stationary rail point, e.g. the apex of a fan strip)."""
        _, su, sv, _, _ = self.frames(u, v)
        n = np.cross(su, sv)
        ln = np.linalg.norm(n, axis=1)
        unit = n / np.maximum(ln, 1e-300)[:, None]
        if not with_validity:
            return unit
        ok = ln > 1e-9 * np.maximum(np.linalg.norm(su, axis=1) * np.linalg.norm(sv, axis=1), 1e-300)
        ok &= np.linalg.norm(su, axis=1) > 1e-9 * np.linalg.norm(sv, axis=1)
        return unit, ok


def has_stationary_rail(A: np.ndarray, B: np.ndarray, rel: float = 1e-6) -> bool:
    """True when consecutive rulings share an end point (a fan strip: one rail stands still), where a
    cubic rail would loop back and fold the surface."""
    L = np.median(np.linalg.norm(np.asarray(B) - np.asarray(A), axis=1))
    seg = np.minimum(np.linalg.norm(np.diff(A, axis=0), axis=1), np.linalg.norm(np.diff(B, axis=0), axis=1))
    return bool(len(seg) and seg.min() <= rel * L)


def rail_degree_with_less_twist(A: np.ndarray, B: np.ndarray, u: np.ndarray, margin: float = np.radians(0.5),
                                samples: int = 8) -> int:
    """3 (cubic rails) unless the cubic ruled surface through the rulings ``A_i B_i`` twists more than
    the piecewise-linear one (the planar-quad strips themselves) by over ``margin`` radians, then 1.

    Interpolating rails with very uneven steps (noisy traced rulings, fans) makes the cubic overshoot
    between rulings, twisting — even folding — a surface whose quads are flat; the linear rails keep
    each strip's own (small) twist.  Exact smooth developables keep their cubic rails."""
    if has_stationary_rail(A, B) or len(A) < 3:
        return 1
    cubic = fit_ruled_patch(A, B, u=u, degree=3)
    linear = fit_ruled_patch(A, B, u=u, degree=1)
    tc = ruling_twist(cubic, sample_parameters(cubic.u, samples)).max()
    tl = ruling_twist(linear, sample_parameters(linear.u, samples)).max()
    return 1 if tc > tl + margin else 3


def fit_ruled_patch(A: np.ndarray, B: np.ndarray, u: np.ndarray | None = None, degree: int | None = 3) -> RuledPatch:
    """Interpolate both rails through the ruling end points at ONE shared parameter list ``u``
    (default :func:`shared_parameters`): cubic (not-a-knot) B-splines with identical knots, so the
    v-iso-curve at ``u_i`` is exactly the ruling ``A_i B_i``.  Fewer than 4 rulings: degree k−1.
    ``degree=None``: cubic unless :func:`has_stationary_rail`, then piecewise linear rails (the planar
    quads of the strips themselves)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    if len(A) < 2:
        raise ValueError("a ruled patch needs at least two rulings")
    u = shared_parameters(A, B) if u is None else np.asarray(u, float)
    if degree is None:
        degree = 1 if has_stationary_rail(A, B) else 3
    k = min(degree, len(A) - 1)
    sa = make_interp_spline(u, A, k=k)
    sb = make_interp_spline(u, B, k=k)
    if not np.array_equal(sa.t, sb.t):  # cannot happen with one parameter list; guard anyway
        raise RuntimeError("rails ended up with different knot vectors")
    return RuledPatch(t=np.asarray(sa.t), degree=k, poles_a=np.asarray(sa.c), poles_b=np.asarray(sb.c), u=u, A=A, B=B)


def share_rail_parameters(rails: list, params: list, degrees: list):
    """One parameter list (and degree) for every group of patches linked by shared rails.

    ``rails[i] = (ids_a, ids_b)`` are the vertex ids of patch ``i``'s rails, ``params[i]`` its own
    parameter list, ``degrees[i]`` its rail degree.  Two patches whose rails have the same vertex
    sequence (either direction) must interpolate it with the same parameters, or the two faces carry
    different curves there and sewing leaves gaps.  Breadth-first over the patches linked this way, each
    patch takes its neighbour's list (reversed as ``1 − u[::-1]`` when the rail runs the other way) and
    the group takes its lowest degree.  Returns ``(params, degrees, shared rail count, conflicts)``;
    a conflict (a cycle asking for a different list) keeps the list already given.
    """
    from collections import defaultdict, deque

    where = defaultdict(list)
    for i, (a, b) in enumerate(rails):
        for ids in (a, b):
            t = tuple(int(x) for x in ids)
            if len(set(t)) < 2:
                continue
            key = min(t, t[::-1])
            where[key].append((i, t != key))
    links = defaultdict(list)
    shared = 0
    for key, users in where.items():
        if len({i for i, _ in users}) < 2:
            continue
        shared += 1
        for i, ri in users:
            for j, rj in users:
                if i != j:
                    links[i].append((j, ri != rj))
    out_u = [np.asarray(u, float) for u in params]
    out_d = list(degrees)
    seen = [False] * len(rails)
    conflicts = 0
    for root in range(len(rails)):
        if seen[root] or root not in links:
            continue
        seen[root] = True
        group, queue = [root], deque([root])
        while queue:
            i = queue.popleft()
            for j, flip in links[i]:
                u = 1.0 - out_u[i][::-1] if flip else out_u[i]
                if not seen[j]:
                    if len(out_u[j]) == len(u):
                        out_u[j] = u.copy()
                    else:
                        conflicts += 1
                    seen[j] = True
                    group.append(j)
                    queue.append(j)
                elif len(out_u[j]) != len(u) or not np.allclose(out_u[j], u, rtol=0, atol=1e-12):
                    conflicts += 1
        low = min(out_d[i] for i in group)
        for i in group:
            out_d[i] = low
    return out_u, out_d, shared, conflicts // 2


# ---------------------------------------------------------------------------------------------
# quality measures
# ---------------------------------------------------------------------------------------------


def _ruling_normals(patch: RuledPatch, u: np.ndarray, nv: int):
    """Unit normals at ``nv`` points along each ruling ``(len(u), nv, 3)``, the first and last defined
    one per ruling, and the validity mask."""
    u = np.asarray(u, float)
    v = np.linspace(0.0, 1.0, nv)
    N, ok = patch.normals(np.repeat(u, nv), np.tile(v, len(u)), with_validity=True)
    N, ok = N.reshape(len(u), nv, 3), ok.reshape(len(u), nv)
    first = np.argmax(ok, axis=1)
    last = nv - 1 - np.argmax(ok[:, ::-1], axis=1)
    rows = np.arange(len(u))
    return N, ok, N[rows, first], N[rows, last]


def ruling_twist(patch: RuledPatch, u: np.ndarray, nv: int = 9) -> np.ndarray:
    """Normal twist along the ruling at each ``u`` (radians): the angle between the surface normals at
    the two ends of the ruling (normals rotate monotonically along a ruling; undefined normals at a
    stationary rail point are skipped).  Zero for a developable ruled surface (the tangent plane is
    constant along a ruling); near 180° where the surface folds over (crossing rails)."""
    _, _, n0, n1 = _ruling_normals(patch, u, nv)
    return np.arctan2(np.linalg.norm(np.cross(n0, n1), axis=1), np.einsum("ij,ij->i", n0, n1))


def sample_parameters(u_rulings: np.ndarray, per_span: int) -> np.ndarray:
    """``per_span`` evenly spaced parameters inside each span ``[u_i, u_{i+1}]`` plus the ends."""
    s = np.linspace(0.0, 1.0, per_span + 1)[:-1]
    u = (u_rulings[:-1, None] + np.diff(u_rulings)[:, None] * s[None, :]).ravel()
    return np.concatenate([u, u_rulings[-1:]])


def deviation_from_strips(patch: RuledPatch, strip_triangles: list, per_span: int = 6, nv: int = 7) -> np.ndarray:
    """Max distance per span from the surface to its mesh strip: sample ``S(u, v)`` for ``u`` inside
    ``[u_i, u_{i+1}]`` and ``v ∈ [0, 1]`` and measure the distance to that strip's triangles
    ``strip_triangles[i] (t,3,3)`` only (far faster than an OCC point projection onto the mesh)."""
    from pipeline.geometry.core.distance import closest_points_on_triangles

    s = np.linspace(0.0, 1.0, per_span + 1)
    v = np.linspace(0.0, 1.0, nv)
    out = np.zeros(len(patch.u) - 1)
    for i, T in enumerate(strip_triangles):
        uu = patch.u[i] + (patch.u[i + 1] - patch.u[i]) * s
        P = patch.evaluate(uu[:, None], v[None, :]).reshape(-1, 3)
        T = np.asarray(T, float)
        PP = np.repeat(P, len(T), axis=0)
        TT = np.tile(T, (len(P), 1, 1))
        C = closest_points_on_triangles(PP, TT[:, 0], TT[:, 1], TT[:, 2])
        d = np.linalg.norm(PP - C, axis=1).reshape(len(P), len(T)).min(axis=1)
        out[i] = d.max()
    return out


def deviation_from_surface(patch: RuledPatch, mesh_distance, per_span: int = 6, nv: int = 7) -> np.ndarray:
    """Max distance per span from the surface to a mesh region given as a
    :class:`~pipeline.geometry.core.distance.MeshDistance` (same samples as :func:`deviation_from_strips`);
    for strips whose own faces are not known exactly (traced rulings cross faces)."""
    s = np.linspace(0.0, 1.0, per_span + 1)
    v = np.linspace(0.0, 1.0, nv)
    u = (patch.u[:-1, None] + (patch.u[1:] - patch.u[:-1])[:, None] * s[None, :])      # (spans, per_span+1)
    P = patch.evaluate(u.reshape(-1, 1), v[None, :]).reshape(-1, 3)
    _, d, _ = mesh_distance.query(P)
    return d.reshape(len(patch.u) - 1, -1).max(axis=1)


def ruling_offset_from_mesh(patch: RuledPatch) -> float:
    """Max distance of the surface's v-iso-lines at the ruling parameters from the mesh rulings."""
    v = np.linspace(0.0, 1.0, 5)
    S = patch.evaluate(patch.u[:, None], v[None, :])
    L = patch.A[:, None, :] * (1 - v)[None, :, None] + patch.B[:, None, :] * v[None, :, None]
    return float(np.linalg.norm(S - L, axis=2).max())


def across_curvature(patch: RuledPatch, u, v, normal_sign: np.ndarray | float = 1.0) -> np.ndarray:
    """Normal curvature across the rulings (direction ⊥ ``S_v`` in the tangent plane) at ``(u, v)``,
    positive when the centre of curvature lies on the side of ``normal_sign · (S_u × S_v)``."""
    _, su, sv, suu, suv = patch.frames(u, v)
    n = np.cross(su, sv)
    n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300) * np.reshape(normal_sign, (-1, 1))
    E, Fm, G = (np.einsum("ij,ij->i", a, b) for a, b in ((su, su), (su, sv), (sv, sv)))
    Lf, Mf = np.einsum("ij,ij->i", suu, n), np.einsum("ij,ij->i", suv, n)
    dv = -Fm / np.maximum(G, 1e-300)
    num = Lf + 2 * Mf * dv
    den = E + 2 * Fm * dv + G * dv * dv
    return num / np.maximum(den, 1e-300)


# ---------------------------------------------------------------------------------------------
# toolpath
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ToolPositions:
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
    N, ok, n0, n1 = _ruling_normals(patch, u, nv)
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


def global_gouge(tip: np.ndarray, axis: np.ndarray, length: np.ndarray, radius: float, points: np.ndarray,
                 tol: float, chunk: int | None = None) -> np.ndarray:
    """Number of ``points`` (mesh vertices and face centroids) inside each cutter cylinder (axis segment
    from ``tip`` over ``length``, radius ``radius``) by more than ``tol``: a point-sampled global
    collision check (a triangle crossing the cutter between its samples is missed)."""
    if chunk is None:  # keep the (chunk, points, 3) temporaries near 50 MB
        chunk = max(1, int(2_000_000 // max(len(points), 1)))
    out = np.zeros(len(tip), dtype=np.int64)
    for s in range(0, len(tip), chunk):
        t, ax, L = tip[s:s + chunk], axis[s:s + chunk], length[s:s + chunk]
        rel = points[None, :, :] - t[:, None, :]
        h = np.einsum("ipj,ij->ip", rel, ax)
        r2 = np.einsum("ipj,ipj->ip", rel, rel) - h * h
        inside = (h > 0) & (h < L[:, None]) & (r2 < (radius - tol) ** 2)
        out[s:s + chunk] = inside.sum(axis=1)
    return out


def write_cl_files(folder: Path, stem: str, rows: list, radius: float) -> list[str]:
    """Write ``<stem>.csv`` and ``<stem>.apt`` (formats in the module docstring). ``rows`` holds tuples
    ``(patch, ruling, u, tip(3), axis(3), local_gouge, global_gouge)`` in cutting order."""
    warn = "UNVERIFIED for any specific machine: simulate and post-process before cutting"
    csv = [f"# devfab flank-milling CL data, {warn}",
           f"# units mm; cylindrical cutter radius {radius:.6g} mm; x,y,z = tool tip; i,j,k = unit tool axis tip->spindle",
           "patch,ruling,u,x,y,z,i,j,k,local_gouge,global_gouge"]
    apt = [f"$$ devfab flank-milling CL data, {warn}", "PARTNO/DEVFAB", "UNITS/MM",
           f"CUTTER/{2 * radius:.6f}", "MULTAX/ON"]
    last = None
    for p, r, u, tip, ax, lg, gg in rows:
        csv.append(f"{p},{r},{u:.9f},{tip[0]:.9f},{tip[1]:.9f},{tip[2]:.9f},{ax[0]:.12f},{ax[1]:.12f},{ax[2]:.12f},"
                   f"{int(lg)},{int(gg)}")
        if p != last:
            apt += [f"$$ patch {p}", "RAPID"]
            last = p
        apt.append(f"GOTO/{tip[0]:.6f},{tip[1]:.6f},{tip[2]:.6f},{ax[0]:.9f},{ax[1]:.9f},{ax[2]:.9f}")
    apt.append("FINI")
    (folder / f"{stem}.csv").write_text("\n".join(csv) + "\n")
    (folder / f"{stem}.apt").write_text("\n".join(apt) + "\n")
    return [f"{stem}.csv", f"{stem}.apt"]


# ---------------------------------------------------------------------------------------------
# OCC: faces, sewing, export, read-back
# ---------------------------------------------------------------------------------------------


def occ_surface(patch: RuledPatch, scale: float = 1.0):
    """``Geom_BSplineSurface`` with the patch's poles (× ``scale``) and knots: u cubic, v degree 1."""
    from OCP.Geom import Geom_BSplineSurface
    from OCP.gp import gp_Pnt
    from OCP.TColgp import TColgp_Array2OfPnt
    from OCP.TColStd import TColStd_Array1OfInteger, TColStd_Array1OfReal

    knots, mults = np.unique(patch.t, return_counts=True)
    npu = len(patch.poles_a)
    poles = TColgp_Array2OfPnt(1, npu, 1, 2)
    for i in range(npu):
        pa, pb = patch.poles_a[i] * scale, patch.poles_b[i] * scale
        poles.SetValue(i + 1, 1, gp_Pnt(*map(float, pa)))
        poles.SetValue(i + 1, 2, gp_Pnt(*map(float, pb)))
    uk = TColStd_Array1OfReal(1, len(knots))
    um = TColStd_Array1OfInteger(1, len(knots))
    for i, (k, m) in enumerate(zip(knots, mults)):
        uk.SetValue(i + 1, float(k))
        um.SetValue(i + 1, int(m))
    vk = TColStd_Array1OfReal(1, 2)
    vm = TColStd_Array1OfInteger(1, 2)
    vk.SetValue(1, 0.0)
    vk.SetValue(2, 1.0)
    vm.SetValue(1, 2)
    vm.SetValue(2, 2)
    return Geom_BSplineSurface(poles, uk, vk, um, vm, patch.degree, 1)


class quiet_stdout:
    """Silence OCC's C++ console output (STEP/IGES statistics) at the file-descriptor level: stages
    must not print."""

    def __enter__(self):
        import os
        import sys

        sys.stdout.flush()
        self._saved = os.dup(1)
        self._null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(self._null, 1)
        return self

    def __exit__(self, *exc):
        import os

        os.dup2(self._saved, 1)
        os.close(self._saved)
        os.close(self._null)
        return False


def build_shell(patches: list, scale: float, tol: float):
    """Faces of all patches sewn together (``BRepBuilderAPI_Sewing`` with ``tol``); returns
    ``(shape, faces, free_edges, valid)``.  A single face that sewing leaves alone is returned in a
    compound of its own."""
    from OCP.BRep import BRep_Builder
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_Sewing
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.TopoDS import TopoDS_Compound

    if not patches:
        raise ValueError("no patches to build")
    sew = BRepBuilderAPI_Sewing(tol)
    faces = []
    for p in patches:
        f = BRepBuilderAPI_MakeFace(occ_surface(p, scale), 1e-7).Face()
        faces.append(f)
        sew.Add(f)
    sew.Perform()
    shape = sew.SewedShape()
    if shape.IsNull():
        comp = TopoDS_Compound()
        b = BRep_Builder()
        b.MakeCompound(comp)
        for f in faces:
            b.Add(comp, f)
        shape = comp
    return shape, faces, int(sew.NbFreeEdges()), bool(BRepCheck_Analyzer(shape).IsValid())


_STEP_TIME = re.compile(r"('\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d')")


def export_step(shape, path: Path) -> None:
    """STEP AP214 in millimetres; the header time stamp is fixed so equal shapes give equal bytes."""
    from OCP.Interface import Interface_Static
    from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer

    Interface_Static.SetCVal_s("write.step.schema", "AP214IS")
    Interface_Static.SetCVal_s("write.step.unit", "MM")
    Interface_Static.SetCVal_s("write.step.product.name", "devfab ruled surfaces")  # else a session counter
    with quiet_stdout():
        w = STEPControl_Writer()
        w.Transfer(shape, STEPControl_AsIs)
        status = int(w.Write(str(path)))
    if status != 1:
        raise RuntimeError(f"STEP writer failed on {path}")
    text = path.read_text()
    text = _STEP_TIME.sub("'1970-01-01T00:00:00'", text, count=1)
    text = re.sub(r"'devfab ruled surfaces \d+'", "'devfab ruled surfaces'", text)  # OCC appends a session counter
    path.write_text(text)


def export_iges(shape, path: Path) -> None:
    """IGES 5.3 (B-spline surfaces, units mm); the global-section dates are fixed for stable bytes."""
    from OCP.IGESControl import IGESControl_Writer

    with quiet_stdout():
        w = IGESControl_Writer("MM", 0)
        w.AddShape(shape)
        w.ComputeModel()
        ok = w.Write(str(path))
    if not ok:
        raise RuntimeError(f"IGES writer failed on {path}")
    lines = path.read_text().splitlines(keepends=True)
    fixed = []
    for line in lines:
        if len(line) >= 73 and line[72] == "G":
            line = re.sub(r"15H\d{8}\.\d{6}", "15H19700101.000000", line)
        fixed.append(line)
    path.write_text("".join(fixed))


def read_step_report(path: Path, iso_samples: int = 7) -> dict:
    """Read a STEP file back with OCC and describe it: validity, shells, faces, B-spline faces, faces of
    degree 1 in v, and the straightness of sampled v-iso-curves (max distance of 9 points on each
    iso-line to the chord through its ends)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepCheck import BRepCheck_Analyzer
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.STEPControl import STEPControl_Reader
    from OCP.TopAbs import TopAbs_FACE, TopAbs_SHELL
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    with quiet_stdout():
        r = STEPControl_Reader()
        status = r.ReadFile(str(path))
        if status == IFSelect_RetDone:
            r.TransferRoots()
    if status != IFSelect_RetDone:
        return {"read": False}
    shape = r.OneShape()
    shells = 0
    ex = TopExp_Explorer(shape, TopAbs_SHELL)
    while ex.More():
        shells += 1
        ex.Next()
    faces = bspline = deg1 = 0
    straight = 0.0
    ex = TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        face = TopoDS.Face_s(ex.Current())
        faces += 1
        ad = BRepAdaptor_Surface(face)
        if ad.GetType() == GeomAbs_BSplineSurface:
            bspline += 1
            if ad.VDegree() == 1:
                deg1 += 1
        surf = BRep_Tool.Surface_s(face)
        u0, u1, v0, v1 = ad.FirstUParameter(), ad.LastUParameter(), ad.FirstVParameter(), ad.LastVParameter()
        for uu in np.linspace(u0, u1, iso_samples):
            pts = np.array([[c for c in (lambda p: (p.X(), p.Y(), p.Z()))(surf.Value(float(uu), float(vv)))]
                            for vv in np.linspace(v0, v1, 9)])
            d = pts[-1] - pts[0]
            Ld = np.linalg.norm(d)
            if Ld > 0:
                straight = max(straight, float(np.linalg.norm(np.cross(pts - pts[0], d / Ld), axis=1).max()))
        ex.Next()
    return {"read": True, "valid": bool(BRepCheck_Analyzer(shape).IsValid()), "shells": shells, "faces": faces,
            "bspline_faces": bspline, "v_degree_1_faces": deg1, "iso_straightness": straight}
