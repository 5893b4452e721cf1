"""Exactly developable test meshes for the strips / milling tests (built here, no files)."""

from __future__ import annotations

import numpy as np


def ruled_grid(A: np.ndarray, B: np.ndarray, rows: int = 4, closed: bool = False):
    """Triangulate the ruled surface with rulings ``A[i] -> B[i]`` (``rows`` edges along each ruling).

    Quads between consecutive rulings are split by one diagonal; with coplanar consecutive rulings the
    result is exactly discrete developable.  ``closed`` joins the last ruling to the first.
    Faces are oriented with normal ``(A[i+1]-A[i]) x (B[i]-A[i])``.
    """
    k = len(A)
    s = np.linspace(0.0, 1.0, rows + 1)
    V = (A[:, None, :] * (1 - s)[None, :, None] + B[:, None, :] * s[None, :, None]).reshape(-1, 3)
    idx = np.arange(k * (rows + 1)).reshape(k, rows + 1)
    F = []
    nseg = k if closed else k - 1
    for i in range(nseg):
        j = (i + 1) % k
        for r in range(rows):
            a, b, c, d = idx[i, r], idx[j, r], idx[j, r + 1], idx[i, r + 1]
            F += [[a, b, c], [a, c, d]]
    return V, np.asarray(F, dtype=np.int64)


def cylinder(k=32, rows=4, radius=1.0, height=2.0, closed=True):
    t = np.linspace(0, 2 * np.pi, k, endpoint=not closed) if not closed else np.arange(k) * 2 * np.pi / k
    A = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(k)], 1)
    B = A + [0, 0, height]
    return ruled_grid(A, B, rows, closed=closed)


def cone(k=24, rows=4, apex=(0, 0, 3.0), radius=1.0, s0=0.3, closed=True):
    t = np.arange(k) * 2 * np.pi / k
    base = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(k)], 1)
    apex = np.asarray(apex, float)
    A = base
    B = apex + s0 * (base - apex)
    return ruled_grid(A, B, rows, closed=closed)


def generalised_cylinder(k=40, rows=3, d=(0.2, 0.1, 1.0)):
    """Rulings parallel to ``d`` through a planar wave curve (an exact developable, open)."""
    t = np.linspace(0, 3, k)
    A = np.stack([t, 0.4 * np.sin(2 * t), np.zeros(k)], 1)
    d = np.asarray(d, float)
    return ruled_grid(A, A + 1.5 * d, rows)


def tangent_developable(k=40, rows=3, a=0.4, b=0.8):
    """Discrete tangent developable of a helix polygon c_i: ruling i lies on the line c_i c_{i+1}
    (consecutive rulings meet at c_{i+1}, hence are coplanar: exactly developable)."""
    t = np.linspace(0, 2.5, k + 2)
    c = np.stack([np.cos(t), np.sin(t), 0.5 * t], 1)
    u = c[1:] - c[:-1]
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    A = c[1:-1] + a * u[:-1]
    B = c[1:-1] + b * u[:-1]
    return ruled_grid(A, B, rows)


def folded_sheet(rows=4, cols_per_panel=3, folds=(0.6, -0.5, 0.7), width=1.0, depth=2.0):
    """A sheet with straight folds (angles ``folds``) between flat panels: piecewise developable, each
    panel a flat region, the folds rulings."""
    ang = 0.0
    heading = []
    for i in range(len(folds) + 1):
        heading.append(ang)
        if i < len(folds):
            ang += folds[i]
    A = []
    x = np.zeros(3)
    for i, hgt in enumerate(heading):
        d = np.array([np.cos(hgt), 0.0, np.sin(hgt)]) * width / cols_per_panel
        for c in range(cols_per_panel):
            A.append(x.copy())
            x = x + d
    A.append(x.copy())
    A = np.asarray(A)
    B = A + [0, depth, 0]
    return ruled_grid(A, B, rows)


def capped_prism(n=6, rows=3, height=1.5):
    """A closed hexagonal prism (all faces planar); the side edges are straight folds."""
    t = np.arange(n) * 2 * np.pi / n
    A = np.stack([np.cos(t), np.sin(t), np.zeros(n)], 1)
    V, F = ruled_grid(A, A + [0, 0, height], rows, closed=True)
    nv = len(V)
    V = np.vstack([V, [0, 0, 0], [0, 0, height]])
    idx = np.arange(n * (rows + 1)).reshape(n, rows + 1)
    caps = []
    for i in range(n):
        j = (i + 1) % n
        caps.append([nv, idx[j, 0], idx[i, 0]])
        caps.append([nv + 1, idx[i, rows], idx[j, rows]])
    return V, np.vstack([F, np.asarray(caps)])


def cylinder_cone(k=24, rows=3):
    """A cylinder (radius 1, z in [0,1]) continued by a cone up to radius 0.5 at z = 2: two developable
    patches meeting at a circular seam."""
    t = np.arange(k) * 2 * np.pi / k
    ring = np.stack([np.cos(t), np.sin(t), np.zeros(k)], 1)
    s = np.linspace(0, 1, rows + 1)
    layers = [ring * 1.0 + [0, 0, z] for z in s]
    for z in s[1:]:
        r = 1.0 - 0.5 * z
        layers.append(ring * r + [0, 0, 1.0 + z])
    L = len(layers)
    V = np.vstack(layers)
    idx = np.arange(L * k).reshape(L, k)
    F = []
    for l in range(L - 1):
        for i in range(k):
            j = (i + 1) % k
            a, b, c, d = idx[l, i], idx[l, j], idx[l + 1, j], idx[l + 1, i]
            F += [[a, b, c], [a, c, d]]
    return V, np.asarray(F, dtype=np.int64)


def twisted_strip(k=48, rows=4, phi=0.3, height=1.0):
    """A NON-developable ruled surface: a band of the one-sheeted hyperboloid, rulings from
    (cos t, sin t, 0) to (cos(t+phi), sin(t+phi), height).  Consecutive rulings are skew, so every quad
    is twisted (its diagonals bend a little) while the rulings bend by about 2π/k."""
    t = np.arange(k) * 2 * np.pi / k
    A = np.stack([np.cos(t), np.sin(t), np.zeros(k)], 1)
    B = np.stack([np.cos(t + phi), np.sin(t + phi), np.full(k, height)], 1)
    return ruled_grid(A, B, rows, closed=True)


def two_generalised_cylinders(k=30, rows=3):
    """Two developable patches with parallel rulings (directions d1 above, d2 below) meeting along a
    planar wave curve, with ruling lengths varying differently on each side: the shared seam rail sits
    between two patches whose own mid-curve parameterisations differ."""
    t = np.linspace(0.0, 3.0, k) ** 1.3
    c = np.stack([t, 0.4 * np.sin(2 * t), np.zeros(k)], 1)
    up = c + (1.0 + 0.5 * np.sin(2 * t))[:, None] * np.array([0.1, 0.3, 1.0])
    down = c + (1.0 + 0.5 * np.cos(3 * t))[:, None] * np.array([0.0, 0.4, -1.0])
    V1, F1 = ruled_grid(c, up, rows)
    V2, F2 = ruled_grid(down, c, rows)
    n1 = len(V1)
    # the last row of grid 2 (s = 1) is the curve c = row 0 of grid 1
    idx2 = np.arange(len(V2)).reshape(k, rows + 1) + n1
    remap = idx2.copy()
    remap[:, rows] = np.arange(k) * (rows + 1)
    keep = np.ones(len(V2), bool)
    keep[np.arange(k) * (rows + 1) + rows] = False
    new_index = np.full(len(V2), -1)
    new_index[keep] = n1 + np.arange(keep.sum())
    full = np.where(keep, new_index, remap.ravel())
    V = np.vstack([V1, V2[keep]])
    F = np.vstack([F1, full[F2]])
    return V, F


def _jittered_delaunay(nu: int, nv: int, seed: int, jitter: float = 0.35):
    """A jittered ``nu × nv`` grid in the unit square, Delaunay-triangulated (edges in no particular
    direction: the rulings of a surface mapped from it are not mesh edges)."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    du, dv = 1.0 / (nu - 1), 1.0 / (nv - 1)
    inner = (u > 0) & (u < 1) & (v > 0) & (v < 1)
    u = u + inner * rng.uniform(-jitter, jitter, u.shape) * du
    v = v + inner * rng.uniform(-jitter, jitter, v.shape) * dv
    UV = np.stack([u.ravel(), v.ravel()], 1)
    F = Delaunay(UV).simplices.astype(np.int64)
    a, b, c = UV[F[:, 0]], UV[F[:, 1]], UV[F[:, 2]]
    flip = ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]) < 0
    F[flip] = F[flip][:, [0, 2, 1]]
    return UV, F


def random_cylinder(nu=40, nv=16, radius=1.0, height=2.0, arc=np.pi, seed=0):
    """An open cylinder sector (angle ``arc``) triangulated irregularly: its rulings (vertical lines)
    cross the mesh edges. Returns ``(V, F)`` with outward normals."""
    UV, F = _jittered_delaunay(nu, nv, seed)
    t = arc * UV[:, 0]
    V = np.stack([radius * np.cos(t), radius * np.sin(t), height * UV[:, 1]], 1)
    return V, F


def random_cone(nu=40, nv=16, apex=(0.0, 0.0, 3.0), radius=1.0, s0=0.3, arc=np.pi, seed=0):
    """An open cone sector from the base circle (``radius``) towards ``apex`` (to the fraction ``s0``),
    triangulated irregularly.  Rulings run through the apex."""
    UV, F = _jittered_delaunay(nu, nv, seed)
    t = arc * UV[:, 0]
    base = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(len(t))], 1)
    apex = np.asarray(apex, float)
    s = UV[:, 1, None] * (1 - s0)
    V = base + s * (apex - base)
    return V, F


def random_developable(kind: str, nu=80, nv=24, seed=0):
    """An exact smooth developable ``X(u, v) = a(u) + v (b(u) − a(u))`` sampled on an irregular
    (jittered Delaunay) grid of ``(u, v)``: ``kind`` is ``"tangent"`` (tangent developable of a helix)
    or ``"wave"`` (generalised cylinder over a planar wave).  Returns ``(V, F)``; the exact rulings
    through surface points are :func:`developable_ruling`'s."""
    UV, F = _jittered_delaunay(nu, nv, seed)
    u, v = UV[:, 0], UV[:, 1]
    if kind == "tangent":
        t = 0.3 + 2.2 * u
        c = np.stack([np.cos(t), np.sin(t), 0.5 * t], 1)
        T = np.stack([-np.sin(t), np.cos(t), 0.5 * np.ones_like(t)], 1) / np.sqrt(1.25)
        V = c + (0.4 + 0.6 * v)[:, None] * T
    elif kind == "wave":
        t = 3.0 * u
        a = np.stack([t, 0.4 * np.sin(2 * t), np.zeros_like(t)], 1)
        d = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
        V = a + 1.5 * v[:, None] * d
    else:
        raise ValueError(kind)
    return V, F


WAVE_DIRECTION = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])


def developable_ruling(kind: str, P: np.ndarray) -> np.ndarray:
    """``(k,3)`` unit direction of the exact ruling through each point ``P (k,3)`` of (or within a
    chordal error of) the surface of :func:`random_developable` (or :func:`random_cylinder`,
    :func:`random_cone` as ``"cylinder"``, ``"cone"``).  For the tangent developable the ruling is the
    helix tangent ``T(t)`` whose forward half-line passes nearest ``P``, found over 20 001 samples of
    ``t`` (a direction error under 0.01° on the surface)."""
    P = np.atleast_2d(np.asarray(P, float))
    if kind == "cylinder":
        return np.tile([0.0, 0.0, 1.0], (len(P), 1))
    if kind == "cone":
        d = np.array([0.0, 0.0, 3.0]) - P
        return d / np.linalg.norm(d, axis=1, keepdims=True)
    if kind == "wave":
        return np.tile(WAVE_DIRECTION, (len(P), 1))
    if kind != "tangent":
        raise ValueError(kind)
    t = np.linspace(0.3, 2.5, 20001)
    c = np.stack([np.cos(t), np.sin(t), 0.5 * t], 1)
    T = np.stack([-np.sin(t), np.cos(t), 0.5 * np.ones_like(t)], 1) / np.sqrt(1.25)
    out = np.empty_like(P)
    for i, p in enumerate(P):         # a loop over the query points (tens of rulings)
        off = np.linalg.norm(np.cross(p - c, T), axis=1)
        off[np.einsum("ij,ij->i", p - c, T) <= 0] = np.inf     # the surface is the forward half-lines
        out[i] = T[np.argmin(off)]
    return out
