"""Boundary First Flattening (Sawhney & Crane 2017) of every disk piece of a cut mesh, with zero
boundary scale factors ``u_B = 0``:

* ``A`` = positive semidefinite cotan Laplacian (``-cotan_laplacian``), ``K`` interior angle defects,
  ``k = π − Σθ`` at boundary vertices (geodesic curvature).
* Yamabe/Cherrier with Dirichlet data ``u_B = 0``:  ``A_II u_I = −K_I``, ``h = −A_BI u_I``,
  target boundary curvature ``k̃ = k − h``.  Per disk ``Σ k̃ = Σ k + Σ K_I = 2π`` (discrete
  Gauss–Bonnet), checked by :func:`bff_flatten` through ``info["turning"]``.
* Boundary curve: tangent angle of edge ``i`` (from loop vertex ``i`` to ``i+1``) is
  ``φ_i = Σ_{j≤i} k̃_j`` (accumulated at the *start* vertex of the edge), target lengths
  ``l*_i = exp((u_i + u_{i+1})/2) l_i = l_i``.
* Closest closed curve in the ``1/l``-weighted norm, solved jointly over all pieces: the two copies
  of a glued (cut) edge share ONE length variable ``s_g`` (weight ``Σ 1/l_i`` over the copies), so
  glued edges get bit-identical target lengths even when they lie in different pieces:
  ``s = s* − W⁻¹Cᵀ(C W⁻¹ Cᵀ)⁻¹ C s*``, ``C`` = the 2×(groups) tangent sums of each piece.
* Interior: harmonic extension of both coordinates with the exact boundary (``A_II x_I = −A_IB x_B``).
  One sparse LU of ``A_II`` serves the Yamabe solve and both extensions.

True lengths: nothing is rescaled. On an intrinsically flat piece (``K_I = 0``) ``u = 0``, ``k̃ = k``,
the curve closes with the 3-D lengths and harmonic extension reproduces the isometric layout exactly.

:func:`clamp_turning` raises target curvatures below a bound (a boundary vertex whose plane angle
would exceed 2π, its two edges crossing) and takes the difference from its loop neighbours.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from pipeline.geometry.core.quantities import corner_angles
from pipeline.geometry.operators.laplacian import cotan_laplacian
from pipeline.geometry.parameterization.pieces import PieceLayout, piece_layout

__all__ = ["bff_flatten", "clamp_turning"]


def _interior_split(A, interior):
    I = np.flatnonzero(interior)
    B = np.flatnonzero(~interior)
    A = A.tocsr()
    return I, B, A[I][:, I].tocsc(), A[I][:, B].tocsc()


def clamp_turning(ktil, loops, lo: float, spread: int = 3, iterations: int = 50) -> tuple[np.ndarray, int]:
    """Raise target curvatures below ``lo`` (scalar or per vertex) to it and take the excess from the ``spread`` loop
    neighbours on each side (equal shares), so every piece keeps Σk̃ = 2π. A boundary vertex whose
    turning is below −π has an interior angle above 2π in the plane: its two edges cross (typically
    at the tip of a slit through a saddle vertex). Returns (k̃, vertices clamped)."""
    ktil = ktil.copy()
    clamped = set()
    lo_all = np.broadcast_to(np.asarray(lo, dtype=np.float64), ktil.shape)
    for L in loops:
        k = ktil[L]
        lo = lo_all[L]
        m = len(L)
        if m < 2 * spread + 2:
            continue
        for _ in range(iterations):
            bad = np.flatnonzero(k < lo - 1e-12)
            if len(bad) == 0:
                break
            for i in bad.tolist():
                e = lo[i] - k[i]
                k[i] = lo[i]
                nb = [(i + d) % m for d in range(-spread, spread + 1) if d != 0]
                k[nb] -= e / len(nb)
                clamped.add(int(L[i]))
        ktil[L] = k
    return ktil, len(clamped)


def bff_flatten(V, F, source=None, layout: PieceLayout | None = None,
                min_turning=None, fixed_lengths=None) -> tuple[np.ndarray, dict]:
    """Boundary First Flattening of every disk piece of the cut mesh ``(V, F)`` (see module docstring).

    ``source`` (n,) maps cut vertices to uncut ones (glued edges share a length), or None.
    Returns ``(uv (n,2), info)``; ``info`` has ``u`` (n,) log scale factors (0 on the boundary),
    ``k_target`` (n,) target boundary curvature (0 inside), ``turning`` (pieces,) Σk̃ per piece,
    ``lengths`` (nb,) final boundary lengths, ``closure`` the largest closure residual relative to
    the piece perimeter, ``layout`` the :class:`PieceLayout`, ``clamped`` the number of boundary
    vertices whose target curvature was raised to ``min_turning`` (see :func:`clamp_turning`; None:
    never — the pure zero-scale-factor BFF), ``k_target_raw`` the target curvature before clamping,
    ``closure_pieces`` (pieces,) each piece's closure residual relative to its perimeter.

    ``fixed_lengths`` (nb,) over the layout's boundary rows: a finite value is the length that edge
    must have (its partner lies in a piece that is not re-flattened), NaN leaves it free; the closure
    projection then moves the free lengths only (see :func:`_closest_closed_lengths`).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    lay = piece_layout(F, n, source) if layout is None else layout
    A = (-cotan_laplacian(V, F)).tocsr()
    interior = np.ones(n, dtype=bool)
    interior[lay.bedges[:, 0]] = False
    I, B, AII, AIB = _interior_split(A, interior)
    theta = corner_angles(V, F)
    asum = np.bincount(F.ravel(), weights=theta.ravel(), minlength=n)
    K = np.where(interior, 2 * np.pi - asum, 0.0)
    u = np.zeros(n)
    solve = spla.splu(AII).solve if len(I) else None
    if len(I):
        u[I] = solve(-K[I])
    h = np.zeros(n)
    h[B] = -(A[B][:, I] @ u[I]) if len(I) else 0.0
    ktil = np.zeros(n)
    ktil[B] = (np.pi - asum[B]) - h[B]

    clamped = 0
    k_raw = ktil
    if min_turning is not None:
        ktil, clamped = clamp_turning(ktil, lay.loops, min_turning)
    a, b = lay.bedges[:, 0], lay.bedges[:, 1]
    l = np.linalg.norm(V[b] - V[a], axis=1)
    lstar = l * np.exp(0.5 * (u[a] + u[b]))       # = l with u_B = 0 (kept for clarity)
    phi = np.empty(len(a))
    turning = np.empty(lay.n_pieces)
    for p in range(lay.n_pieces):
        s = slice(lay.offsets[p], lay.offsets[p + 1])
        c = np.cumsum(ktil[a[s]])
        phi[s] = c
        turning[p] = c[-1]
    T = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    lt = _closest_closed_lengths(lstar, l, T, lay, fixed_lengths)
    X = np.zeros((n, 2))
    closure_p = np.zeros(lay.n_pieces)
    for p in range(lay.n_pieces):
        s = slice(lay.offsets[p], lay.offsets[p + 1])
        steps = lt[s, None] * T[s]
        pts = np.cumsum(steps, axis=0)
        X[a[s][1:]] = pts[:-1]
        X[a[s][0]] = 0.0
        closure_p[p] = float(np.linalg.norm(pts[-1]) / max(lt[s].sum(), 1e-300))
    closure = float(closure_p.max()) if lay.n_pieces else 0.0
    if len(I):
        rhs = -(AIB @ X[B])
        X[I, 0] = solve(rhs[:, 0])
        X[I, 1] = solve(rhs[:, 1])
    return X, {"u": u, "k_target": ktil, "turning": turning, "lengths": lt, "closure": closure,
               "closure_pieces": closure_p, "layout": lay, "clamped": clamped,
               "k_target_raw": k_raw}


def _closest_closed_lengths(lstar, l, T, lay: PieceLayout, fixed=None) -> np.ndarray:
    """Lengths closest to ``lstar`` in the 1/l-weighted norm such that every piece's curve closes;
    edges in one glue group share one variable.

    ``s = s* − W⁻¹Cᵀ(C W⁻¹ Cᵀ)⁻¹ C s*`` (the closure projection of BFF). A group with a ``fixed``
    length (finite entry) starts at that value and gets ``W⁻¹ = 0``: it is a constant of the
    constraint ``C_free s_free = −C_fixed s_fixed`` and the projection moves the free groups only."""
    g = lay.group
    ng = int(g.max()) + 1 if len(g) else 0
    w = np.bincount(g, weights=1.0 / l, minlength=ng)                 # Σ 1/l_i per group
    sstar = np.bincount(g, weights=lstar / l, minlength=ng) / w       # weighted mean target
    winv = 1.0 / w
    if fixed is not None:
        fx = np.isfinite(fixed)
        sstar[g[fx]] = fixed[fx]
        winv[g[fx]] = 0.0
    P = lay.n_pieces
    rows = np.concatenate([2 * lay.bpiece, 2 * lay.bpiece + 1])
    cols = np.concatenate([g, g])
    C = sp.coo_matrix((np.concatenate([T[:, 0], T[:, 1]]), (rows, cols)), shape=(2 * P, ng)).tocsr()
    Winv = sp.diags(winv)
    S = C @ Winv @ C.T
    # S can be singular: the two copies of a glued edge can cancel in a piece's closure (a cylinder cut
    # along a generator closes in x whatever the shared length). A tiny shift makes it invertible; the
    # null space of S is that of Cᵀ, so whatever λ picks up there never reaches s = s* − W⁻¹Cᵀλ.
    eps = 1e-13 * max(float(abs(S.diagonal()).max()), 1e-300)
    if P <= 500:
        import scipy.linalg as sla

        lu = sla.lu_factor(S.toarray() + eps * np.eye(2 * P), check_finite=False)
        solve = lambda r: sla.lu_solve(lu, r, check_finite=False)  # noqa: E731
    else:
        solve = spla.splu((S + eps * sp.identity(2 * P)).tocsc()).solve
    s = sstar.copy()
    for _ in range(2):   # second pass against round-off
        s = s - (Winv @ (C.T @ solve(C @ s)))
    return s[g]
