"""Compiled (numba) loops for the developability energies of :mod:`.energies` and the develop finishes.

Each function is one pass over faces, corners or stars that numpy would split into many array
passes; they are plain sequential loops (``njit``, no ``parallel``: the flow runs single-threaded on
a shared machine), compiled once and cached on disk (``cache=True``: in the package's
``__pycache__`` or, where that is not writable, numba's user cache / ``NUMBA_CACHE_DIR``).  No
``fastmath``: every sum and product is evaluated in the order written, so a kernel that mirrors a
numpy expression (face geometry, the reverse pass, sums in corner order as ``np.bincount`` does)
gives the same bits as that expression.  Arrays are float64 / int64, C-contiguous.

Contents: the face geometry (:func:`face_geometry`), the shared reverse pass
(:func:`backprop`), a symmetric 3×3 eigen-solver (:func:`smallest_eigenpair3`, cyclic Jacobi;
batched: :func:`smallest_eigenvectors3`, :func:`smallest_eigenpairs3`), the covariance energy's forward pass and adjoints
(:func:`cov_adjoints`), the L∞ covariance candidate search (:func:`cov_max_search`), the log map
of the enhanced energies (:func:`log_map`, :func:`log_map_backprop`) and the enhanced covariance's
2×2 part (:func:`cov_enhanced_adjoints`); for the finishes (:mod:`.hinge_finish`, :mod:`.snap`),
each the same bits as the numpy/scipy code it replaced: the Gauss–Newton product of the hinge
finish (:func:`normal_matvec`) and its diagonal (:func:`weighted_column_sums_of_squares`), the star
moments (:func:`area_normal_moments`), the hinge residual rows (:func:`triangle_frames`,
:func:`star_plane_rows`), the corner-angle gradients and defect Jacobian entries
(:func:`corner_angle_gradient_blocks`, :func:`defect_jacobian_values`) and the corner sines and
cosines (:func:`corner_sin_cos`).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.compiled import compiled

# Cyclic Jacobi stops after the first sweep that finds every off-diagonal entry negligible (adding it
# to either diagonal entry it couples changes nothing in floating point), or after this many sweeps.
_JACOBI_MAX_SWEEPS = 30


@compiled
def face_geometry(V, F, with_angles):
    """Per-face edge vectors, normals and corner angles of the triangles ``F (m,3)`` on ``V (n,3)``.

    Returns ``Ec (3,m,3)`` (component-major edge vectors, ``Ec[x, f, c]`` = component ``x`` of
    ``E_c = x_{c+2} − x_{c+1}``), ``cross (m,3) = E_1 × E_2 = 2 A_f N_f``, ``dbl (m,) = |cross|``,
    ``N (m,3) = cross / dbl``, ``theta (m,3) = atan2(2 A_f, −E_{c+1}·E_{c+2})`` and
    ``L2 (m,3) = |E_c|²`` (the last two left uninitialised unless ``with_angles``).
    """
    m = F.shape[0]
    Ec = np.empty((3, m, 3))
    cross = np.empty((m, 3))
    dbl = np.empty(m)
    N = np.empty((m, 3))
    theta = np.empty((m, 3))
    L2 = np.empty((m, 3))
    for f in range(m):
        for c in range(3):
            a = F[f, (c + 1) % 3]
            b = F[f, (c + 2) % 3]
            for x in range(3):
                Ec[x, f, c] = V[b, x] - V[a, x]
        a0, a1, a2 = Ec[0, f, 1], Ec[1, f, 1], Ec[2, f, 1]
        b0, b1, b2 = Ec[0, f, 2], Ec[1, f, 2], Ec[2, f, 2]
        c0 = a1 * b2 - a2 * b1
        c1 = a2 * b0 - a0 * b2
        c2 = a0 * b1 - a1 * b0
        cross[f, 0], cross[f, 1], cross[f, 2] = c0, c1, c2
        d = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        dbl[f] = d
        N[f, 0], N[f, 1], N[f, 2] = c0 / d, c1 / d, c2 / d
        if not with_angles:
            continue
        for c in range(3):
            p = (c + 1) % 3
            q = (c + 2) % 3
            dots = Ec[0, f, p] * Ec[0, f, q] + Ec[1, f, p] * Ec[1, f, q] + Ec[2, f, p] * Ec[2, f, q]
            theta[f, c] = math.atan2(d, -dots)
            ex, ey, ez = Ec[0, f, c], Ec[1, f, c], Ec[2, f, c]
            L2[f, c] = ex * ex + ey * ey + ez * ez
    return Ec, cross, dbl, N, theta, L2


@compiled
def backprop(F, n, Ec, dbl, N, L2, gN, gtheta, garea, use_gN, use_gtheta, use_garea):
    """Vertex gradient ``(n,3)`` from face adjoints (the reverse pass of :func:`.energies._backprop`).

    ``gN (m,3)`` ∂E/∂N_f (its normal component is removed), ``gtheta (m,3)`` ∂E/∂θ per corner,
    ``garea (m,3)`` ∂E/∂(A_f N_f); the ``use_*`` flags say which are given.  Per face, with
    ``h = (I − N Nᵀ) gN / (2 A_f) + ½ garea``: corner ``c`` gets ``h × E_c`` plus, per edge ``e``
    (opposite corner ``e``) and ``s_e = (∂E/∂θ_{e+1} − ∂E/∂θ_{e+2}) / |E_e|²``,
    ``+s_e N × E_e`` at corner ``e+2`` and ``−s_e N × E_e`` at corner ``e+1``; corner values are
    summed into the vertices face by face (the order of ``np.bincount`` over ``F.ravel()``).
    """
    m = F.shape[0]
    out = np.zeros((n, 3))
    G = np.empty((3, 3))  # [corner, coordinate]
    Y = np.empty((3, 3))  # [edge, coordinate]
    for f in range(m):
        hx = 0.0
        hy = 0.0
        hz = 0.0
        nx, ny, nz = N[f, 0], N[f, 1], N[f, 2]
        if use_gN:
            gx, gy, gz = gN[f, 0], gN[f, 1], gN[f, 2]
            t = gx * nx + gy * ny + gz * nz
            gx = gx - t * nx
            gy = gy - t * ny
            gz = gz - t * nz
            r = 1.0 / dbl[f]
            hx, hy, hz = gx * r, gy * r, gz * r
            if use_garea:
                hx = hx + 0.5 * garea[f, 0]
                hy = hy + 0.5 * garea[f, 1]
                hz = hz + 0.5 * garea[f, 2]
        elif use_garea:
            hx, hy, hz = 0.5 * garea[f, 0], 0.5 * garea[f, 1], 0.5 * garea[f, 2]
        for c in range(3):
            ex, ey, ez = Ec[0, f, c], Ec[1, f, c], Ec[2, f, c]
            G[c, 0] = hy * ez - hz * ey
            G[c, 1] = hz * ex - hx * ez
            G[c, 2] = hx * ey - hy * ex
        if use_gtheta:
            for e in range(3):
                s = (gtheta[f, (e + 1) % 3] - gtheta[f, (e + 2) % 3]) / L2[f, e]
                ex, ey, ez = Ec[0, f, e], Ec[1, f, e], Ec[2, f, e]
                Y[e, 0] = (ny * ez - nz * ey) * s
                Y[e, 1] = (nz * ex - nx * ez) * s
                Y[e, 2] = (nx * ey - ny * ex) * s
            for c in range(3):
                for x in range(3):
                    G[c, x] = G[c, x] + Y[(c + 2) % 3, x]
                    G[c, x] = G[c, x] - Y[(c + 1) % 3, x]
        for c in range(3):
            v = F[f, c]
            for x in range(3):
                out[v, x] += G[c, x]
    return out


@compiled
def smallest_eigenpair3(a00, a01, a02, a11, a12, a22, X):
    """Smallest eigenvalue of the symmetric 3×3 matrix with upper entries ``a..`` and its unit
    eigenvector, written to ``X (3,)``; returns the eigenvalue.

    Cyclic Jacobi: rotations ``(p, q) = (0,1), (0,2), (1,2)`` annihilate the off-diagonal entries
    (rotation angle from ``t = sgn(τ)/(|τ| + √(τ²+1))``, ``τ = (a_qq − a_pp)/(2 a_pq)``, the
    smaller root, so each rotation is by at most 45°) until every off-diagonal entry is too
    small to change the diagonal entries it couples.  Jacobi is backward stable and its
    eigenvectors stay orthonormal to rounding also for repeated eigenvalues (a flat star's matrix
    ``θ N Nᵀ`` has a double zero): any orthonormal basis of the eigenspace comes out.  Non-finite
    input gives NaN.
    """
    A = np.empty((3, 3))
    A[0, 0], A[0, 1], A[0, 2] = a00, a01, a02
    A[1, 0], A[1, 1], A[1, 2] = a01, a11, a12
    A[2, 0], A[2, 1], A[2, 2] = a02, a12, a22
    Q = np.zeros((3, 3))
    Q[0, 0] = Q[1, 1] = Q[2, 2] = 1.0
    if not (math.isfinite(a00) and math.isfinite(a01) and math.isfinite(a02)
            and math.isfinite(a11) and math.isfinite(a12) and math.isfinite(a22)):
        X[0] = X[1] = X[2] = math.nan
        return math.nan
    for _sweep in range(_JACOBI_MAX_SWEEPS):
        rotated = False
        for k in range(3):
            p = 0 if k < 2 else 1
            q = 1 if k == 0 else 2
            apq = A[p, q]
            app, aqq = A[p, p], A[q, q]
            # negligible: adding it to either diagonal entry changes nothing
            if abs(app) + abs(apq) == abs(app) and abs(aqq) + abs(apq) == abs(aqq):
                A[p, q] = A[q, p] = 0.0
                continue
            rotated = True
            tau = (aqq - app) / (2.0 * apq)
            if abs(tau) > 1e150:
                t = 0.5 / tau
            else:
                t = 1.0 / (abs(tau) + math.sqrt(tau * tau + 1.0))
                if tau < 0.0:
                    t = -t
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            A[p, p] = app - t * apq
            A[q, q] = aqq + t * apq
            A[p, q] = A[q, p] = 0.0
            r = 3 - p - q  # the third index
            arp, arq = A[r, p], A[r, q]
            A[r, p] = A[p, r] = c * arp - s * arq
            A[r, q] = A[q, r] = s * arp + c * arq
            for i in range(3):
                qip, qiq = Q[i, p], Q[i, q]
                Q[i, p] = c * qip - s * qiq
                Q[i, q] = s * qip + c * qiq
        if not rotated:
            break
    j = 0
    if A[1, 1] < A[j, j]:
        j = 1
    if A[2, 2] < A[j, j]:
        j = 2
    X[0], X[1], X[2] = Q[0, j], Q[1, j], Q[2, j]
    return A[j, j]


@compiled
def smallest_eigenpairs3(A):
    """``(λ (k,), U (k,3))``: the smallest eigenvalue of each symmetric matrix of ``A (k,3,3)`` and
    its unit eigenvector (:func:`smallest_eigenpair3`; the upper triangle is read)."""
    k = A.shape[0]
    lam = np.empty(k)
    out = np.empty((k, 3))
    x = np.empty(3)
    for i in range(k):
        lam[i] = smallest_eigenpair3(A[i, 0, 0], A[i, 0, 1], A[i, 0, 2], A[i, 1, 1], A[i, 1, 2], A[i, 2, 2], x)
        out[i, 0], out[i, 1], out[i, 2] = x[0], x[1], x[2]
    return lam, out


@compiled
def smallest_eigenvectors3(A):
    """Unit eigenvectors ``(k,3)`` of the smallest eigenvalues of the symmetric matrices ``A (k,3,3)``
    (the vectors of :func:`smallest_eigenpairs3`)."""
    return smallest_eigenpairs3(A)[1]


@compiled
def cov_adjoints(n, active, cidx, cv, theta, N):
    """Covariance energy (7.4)–(7.5) per vertex and its face adjoints.

    ``active (n,) bool``; ``cidx (c,)`` the flat indices ``3 f + j`` of the corners at active
    vertices (ascending) and ``cv (c,)`` their vertices; ``theta (m,3)``, ``N (m,3)``.  Per active
    vertex ``i``: ``A_i = Σ_f θ_i^f N_f N_fᵀ`` (summed in corner order), ``x`` its smallest
    eigenvector (:func:`smallest_eigenpair3`), ``E_i = Σ_f θ_i^f (x·N_f)²`` (the Rayleigh
    quotient, non-negative and accurate near zero).  Returns ``E (n,)``,
    ``gN (m,3) = Σ_{active corners of f} 2 θ (x·N_f) x`` and ``gtheta (m,3) = (x·N_f)²`` at
    active corners (0 elsewhere) — the adjoints of (C.4).
    """
    m = N.shape[0]
    nc = cidx.shape[0]
    A = np.zeros((n, 6))
    for t in range(nc):
        f = cidx[t] // 3
        v = cv[t]
        w = theta[f, cidx[t] - 3 * f]
        n0, n1, n2 = N[f, 0], N[f, 1], N[f, 2]
        w0, w1, w2 = w * n0, w * n1, w * n2
        A[v, 0] += w0 * n0
        A[v, 1] += w0 * n1
        A[v, 2] += w0 * n2
        A[v, 3] += w1 * n1
        A[v, 4] += w1 * n2
        A[v, 5] += w2 * n2
    X = np.zeros((n, 3))
    x = np.empty(3)
    for v in range(n):
        if active[v]:
            smallest_eigenpair3(A[v, 0], A[v, 1], A[v, 2], A[v, 3], A[v, 4], A[v, 5], x)
            X[v, 0], X[v, 1], X[v, 2] = x[0], x[1], x[2]
    E = np.zeros(n)
    gN = np.zeros((m, 3))
    gtheta = np.zeros((m, 3))
    for t in range(nc):
        f = cidx[t] // 3
        j = cidx[t] - 3 * f
        v = cv[t]
        w = theta[f, j]
        x0, x1, x2 = X[v, 0], X[v, 1], X[v, 2]
        xn = x0 * N[f, 0] + x1 * N[f, 1] + x2 * N[f, 2]
        E[v] += w * xn * xn
        gtheta[f, j] = xn * xn
        s = 2.0 * w * xn
        gN[f, 0] += s * x0
        gN[f, 1] += s * x1
        gN[f, 2] += s * x2
    return E, gN, gtheta


@compiled
def cov_max_search(N, faces, sdiff_a, sdiff_b, sdiff_s, tri, tri_ib, tri_ic, tol):
    """The minimising candidate of (7.8) for each star of one valence group.

    ``N (m,3)`` unit face normals, ``faces (k,d)`` the stars, and the group's tables
    (:class:`.energies.ValenceGroup`): signed site differences ``D_r = s_r N_{b_r} − N_{a_r}``,
    candidate centres ``c_t = D_{ib_t} × D_{ic_t}`` of the triples ``tri (T,3)``.  Returns
    ``t (k,)`` and ``φ_t (k,)``, ``φ_t = max_f (c_t·N_f)² / |c_t|²`` of the first minimiser over
    the candidates with ``|c_t|² > tol`` (``t = 0, φ = inf`` when there is none).

    Per star: the ``T`` centres, then one branch-free pass per face over all candidates
    (vectorised by the compiler), then the minimum.  A star with a non-finite normal
    (zero-area face) gets what numpy gives (``max`` propagates NaN, ``argmin`` takes the first).
    """
    k, d = faces.shape
    R = sdiff_a.shape[0]
    T = tri_ib.shape[0]
    Ns = np.empty((d, 3))
    D = np.empty((R, 3))
    cx = np.empty(T)
    cy = np.empty(T)
    cz = np.empty(T)
    cn = np.empty(T)
    pm = np.empty(T)
    t_out = np.zeros(k, dtype=np.int64)
    phi_out = np.empty(k)
    for i in range(k):
        finite = True
        for s in range(d):
            f = faces[i, s]
            for x in range(3):
                Ns[s, x] = N[f, x]
                if not math.isfinite(N[f, x]):
                    finite = False
        for r in range(R):
            sg = sdiff_s[r]
            for x in range(3):
                D[r, x] = sg * Ns[sdiff_b[r], x] - Ns[sdiff_a[r], x]
        for t in range(T):
            ib, ic = tri_ib[t], tri_ic[t]
            b0, b1, b2 = D[ib, 0], D[ib, 1], D[ib, 2]
            e0, e1, e2 = D[ic, 0], D[ic, 1], D[ic, 2]
            c0 = b1 * e2 - b2 * e1
            c1 = b2 * e0 - b0 * e2
            c2 = b0 * e1 - b1 * e0
            cx[t], cy[t], cz[t] = c0, c1, c2
            cn[t] = c0 * c0 + c1 * c1 + c2 * c2
            pm[t] = 0.0
        if finite:
            for f in range(d):
                n0, n1, n2 = Ns[f, 0], Ns[f, 1], Ns[f, 2]
                for t in range(T):
                    pf = cx[t] * n0 + cy[t] * n1 + cz[t] * n2
                    pf = pf * pf
                    pm[t] = pf if pf > pm[t] else pm[t]
        else:
            for f in range(d):
                n0, n1, n2 = Ns[f, 0], Ns[f, 1], Ns[f, 2]
                for t in range(T):
                    pf = cx[t] * n0 + cy[t] * n1 + cz[t] * n2
                    pf = pf * pf
                    if not math.isnan(pm[t]) and (math.isnan(pf) or pf > pm[t]):
                        pm[t] = pf
        best = math.inf
        best_t = 0
        for t in range(T):
            phi = pm[t] / cn[t] if cn[t] > tol else math.inf
            if math.isnan(phi):
                best, best_t = phi, t
                break
            if phi < best:
                best, best_t = phi, t
        t_out[i] = best_t
        phi_out[i] = best
    return t_out, phi_out


@compiled
def log_map(n, F, cidx, cv, N, cross, theta, angle_weighted, small_sin):
    """The log map of the enhanced energies (see :class:`.energies._LogMap`).

    Inputs: ``n`` vertices, faces ``F (m,3)``, the active corners ``cidx (c,)`` (flat ``3 f + j``)
    with vertices ``cv (c,)``, ``N, cross, theta (m,3)`` of :func:`face_geometry`;
    ``angle_weighted``: vertex normal ``∝ Σ θ N_f`` instead of ``Σ A_f N_f``; below
    ``small_sin`` (and ``c > 0``) the Taylor series of ``φ/s`` and its derivative are used.
    Per vertex: ``M_i`` (summed over all corners in corner order), ``|M_i|``, ``N_i = M_i/|M_i|``
    and the tangent basis ``e1 = N_i × a/|·|`` (``a = e_x`` if ``|N_i,x| < 0.9`` else ``e_y``),
    ``e2 = N_i × e1``.  Per active corner (component-major ``(3,c)`` vectors): ``N_f``, ``N_i``,
    ``c = N_f·N_i``, ``w = N_f − c N_i``, ``φ/s`` and ``κ = d(φ/s)/dc`` (``s = |w|``,
    ``φ = atan2(s, c)``), ``Ñ = (φ/s) w`` and its tangent coordinates ``p1 = Ñ·e1``, ``p2 = Ñ·e2``.
    Returns ``(normM, Nv, e1, e2, Nf, Nvc, c, w, ratio, kappa, Nt, p1, p2)``.
    """
    m = F.shape[0]
    M = np.zeros((n, 3))
    for f in range(m):
        for j in range(3):
            v = F[f, j]
            if angle_weighted:
                w = theta[f, j]
                M[v, 0] += w * N[f, 0]
                M[v, 1] += w * N[f, 1]
                M[v, 2] += w * N[f, 2]
            else:
                M[v, 0] += 0.5 * cross[f, 0]
                M[v, 1] += 0.5 * cross[f, 1]
                M[v, 2] += 0.5 * cross[f, 2]
    normM = np.empty(n)
    Nv = np.empty((n, 3))
    e1 = np.empty((n, 3))
    e2 = np.empty((n, 3))
    for v in range(n):
        m0, m1, m2 = M[v, 0], M[v, 1], M[v, 2]
        nm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        normM[v] = nm
        r = nm if nm > 0 else 1.0
        q0, q1, q2 = m0 / r, m1 / r, m2 / r
        Nv[v, 0], Nv[v, 1], Nv[v, 2] = q0, q1, q2
        if abs(q0) < 0.9:
            a0, a1, a2 = 1.0, 0.0, 0.0
        else:
            a0, a1, a2 = 0.0, 1.0, 0.0
        u0 = q1 * a2 - q2 * a1
        u1 = q2 * a0 - q0 * a2
        u2 = q0 * a1 - q1 * a0
        un = max(math.sqrt(u0 * u0 + u1 * u1 + u2 * u2), 1e-300)
        u0, u1, u2 = u0 / un, u1 / un, u2 / un
        e1[v, 0], e1[v, 1], e1[v, 2] = u0, u1, u2
        e2[v, 0] = q1 * u2 - q2 * u1
        e2[v, 1] = q2 * u0 - q0 * u2
        e2[v, 2] = q0 * u1 - q1 * u0
    nc = cidx.shape[0]
    Nf = np.empty((3, nc))
    Nvc = np.empty((3, nc))
    W = np.empty((3, nc))
    Nt = np.empty((3, nc))
    cc = np.empty(nc)
    ratio = np.empty(nc)
    kappa = np.empty(nc)
    p1 = np.empty(nc)
    p2 = np.empty(nc)
    for t in range(nc):
        f = cidx[t] // 3
        v = cv[t]
        nf0, nf1, nf2 = N[f, 0], N[f, 1], N[f, 2]
        nv0, nv1, nv2 = Nv[v, 0], Nv[v, 1], Nv[v, 2]
        c = nf0 * nv0 + nf1 * nv1 + nf2 * nv2
        w0, w1, w2 = nf0 - c * nv0, nf1 - c * nv1, nf2 - c * nv2
        s = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        phi = math.atan2(s, c)
        phi2 = phi * phi
        if s < small_sin and c > 0:
            rt = 1.0 + phi2 / 6.0
            kp = -1.0 / 3.0 - 2.0 * phi2 / 15.0
        else:
            ss = max(s, 1e-300)
            rt = phi / ss
            kp = (phi * c - s) / (ss * ss * ss)
        Nf[0, t], Nf[1, t], Nf[2, t] = nf0, nf1, nf2
        Nvc[0, t], Nvc[1, t], Nvc[2, t] = nv0, nv1, nv2
        W[0, t], W[1, t], W[2, t] = w0, w1, w2
        t0, t1, t2 = rt * w0, rt * w1, rt * w2
        Nt[0, t], Nt[1, t], Nt[2, t] = t0, t1, t2
        cc[t] = c
        ratio[t] = rt
        kappa[t] = kp
        p1[t] = t0 * e1[v, 0] + t1 * e1[v, 1] + t2 * e1[v, 2]
        p2[t] = t0 * e2[v, 0] + t1 * e2[v, 1] + t2 * e2[v, 2]
    return normM, Nv, e1, e2, Nf, Nvc, cc, W, ratio, kappa, Nt, p1, p2


@compiled
def log_map_backprop(n, F, cidx, cv, N, theta, normM, Nv, Nf, Nvc, cc, W, ratio, kappa,
                     gNt, gNv, angle_weighted):
    """Adjoints of the log map (see :meth:`.energies._LogMap.backprop`).

    ``gNt (3,c)`` ∂E/∂Ñ per active corner, ``gNv (n,3)`` a direct ∂E/∂N_i (zeros if none), the
    rest from :func:`log_map`.  Per corner ``α = κ (g·w) − (φ/s)(g·N_i)``,
    ``∂E/∂N_f = α N_i + (φ/s) g``, ``∂E/∂N_i += α N_f − (φ/s) c g``; then through
    ``N_i = M_i/|M_i|``: ``∂E/∂M_i = (I − N_i N_iᵀ) ∂E/∂N_i / |M_i|``, which reaches every
    corner of ``i``: as ∂E/∂(A_f N_f) (area weights) or, for the angle weights ``M_i = Σ θ N_f``,
    ``θ ∂E/∂M_i`` into ∂E/∂N_f and ``∂E/∂M_i · N_f`` into ∂E/∂θ.  Returns face-indexed
    ``(gN, garea, gtheta)`` ``(m,3)`` (the unused one of ``garea`` / ``gtheta`` is zeros).
    """
    m = F.shape[0]
    nc = cidx.shape[0]
    gV = np.zeros((n, 3))
    gNc = np.zeros((m, 3, 3))  # per corner
    for t in range(nc):
        f = cidx[t] // 3
        j = cidx[t] - 3 * f
        v = cv[t]
        g0, g1, g2 = gNt[0, t], gNt[1, t], gNt[2, t]
        rt = ratio[t]
        alpha = kappa[t] * (g0 * W[0, t] + g1 * W[1, t] + g2 * W[2, t]) - rt * (
            g0 * Nvc[0, t] + g1 * Nvc[1, t] + g2 * Nvc[2, t]
        )
        gNc[f, j, 0] = alpha * Nvc[0, t] + rt * g0
        gNc[f, j, 1] = alpha * Nvc[1, t] + rt * g1
        gNc[f, j, 2] = alpha * Nvc[2, t] + rt * g2
        rc = rt * cc[t]
        gV[v, 0] += alpha * Nf[0, t] - rc * g0
        gV[v, 1] += alpha * Nf[1, t] - rc * g1
        gV[v, 2] += alpha * Nf[2, t] - rc * g2
    for v in range(n):
        x0 = gV[v, 0] + gNv[v, 0]
        x1 = gV[v, 1] + gNv[v, 1]
        x2 = gV[v, 2] + gNv[v, 2]
        d = x0 * Nv[v, 0] + x1 * Nv[v, 1] + x2 * Nv[v, 2]
        x0 = x0 - d * Nv[v, 0]
        x1 = x1 - d * Nv[v, 1]
        x2 = x2 - d * Nv[v, 2]
        r = normM[v] if normM[v] > 0 else 1.0
        gV[v, 0], gV[v, 1], gV[v, 2] = x0 / r, x1 / r, x2 / r
    gN = np.zeros((m, 3))
    garea = np.zeros((m, 3))
    gtheta = np.zeros((m, 3))
    for f in range(m):
        for j in range(3):
            v = F[f, j]
            if angle_weighted:
                th = theta[f, j]
                for x in range(3):
                    gNc[f, j, x] = gNc[f, j, x] + th * gV[v, x]
                gtheta[f, j] = gV[v, 0] * N[f, 0] + gV[v, 1] * N[f, 1] + gV[v, 2] * N[f, 2]
            else:
                for x in range(3):
                    garea[f, x] += gV[v, x]
        for x in range(3):
            gN[f, x] = gNc[f, 0, x] + gNc[f, 1, x] + gNc[f, 2, x]
    return gN, garea, gtheta


@compiled
def cov_enhanced_adjoints(n, active, cidx, cv, theta, p1, p2, e1, e2):
    """Enhanced covariance energy (7.6) per vertex and its log-map adjoints.

    Per active vertex the 2×2 matrix ``Ã = Σ θ (p1, p2)(p1, p2)ᵀ`` (corner order), the direction of
    its smaller eigenvalue ``x = (−sin α, cos α)``, ``α = ½ atan2(2 Ã₁₂, Ã₁₁ − Ã₂₂)``, and
    ``E_i = Σ θ (x·p)²``.  Returns ``E (n,)``, ``gNt (3,c) = 2 θ (x·p) X`` (``X = x₁ e1 + x₂ e2``)
    and ``gtheta (m,3) = (x·p)²`` at active corners.
    """
    m = theta.shape[0]
    nc = cidx.shape[0]
    S = np.zeros((n, 3))
    th = np.empty(nc)
    for t in range(nc):
        f = cidx[t] // 3
        w = theta[f, cidx[t] - 3 * f]
        th[t] = w
        v = cv[t]
        S[v, 0] += w * p1[t] * p1[t]
        S[v, 1] += w * p1[t] * p2[t]
        S[v, 2] += w * p2[t] * p2[t]
    x1 = np.zeros(n)
    x2 = np.zeros(n)
    for v in range(n):
        if active[v]:
            ang = 0.5 * math.atan2(2.0 * S[v, 1], S[v, 0] - S[v, 2])
            x1[v] = -math.sin(ang)
            x2[v] = math.cos(ang)
    E = np.zeros(n)
    gNt = np.empty((3, nc))
    gtheta = np.zeros((m, 3))
    for t in range(nc):
        v = cv[t]
        f = cidx[t] // 3
        xn = x1[v] * p1[t] + x2[v] * p2[t]
        w = th[t]
        E[v] += w * xn * xn
        gtheta[f, cidx[t] - 3 * f] = xn * xn
        s = 2.0 * w * xn
        for x in range(3):
            gNt[x, t] = s * (x1[v] * e1[v, x] + x2[v] * e2[v, x])
    return E, gNt, gtheta


@compiled
def _add_row_block_gram(blocks, cols, w, x, out):
    """``out += Jᵀ (w ∘ (J x))`` for a matrix J whose row i has nine entries ``blocks[i] (9,)`` in
    the columns ``cols[i, a] + d`` (a, d = 0..2: three vertices' three coordinates, in that order;
    the star-plane residuals' Jacobian). ``(J x)_i`` is summed in that order from 0 (as scipy's
    ``csr_matvec``) and scattered in the same order (as its ``csc_matvec`` of ``Jᵀ``): the same
    bits as ``J.T @ (w * (J @ x))``. ``cols`` unsigned: numba then skips negative-index handling."""
    for i in range(cols.shape[0]):
        t = 0.0
        for a in range(3):
            c = cols[i, a]
            t += blocks[i, 3 * a] * x[c]
            t += blocks[i, 3 * a + 1] * x[c + 1]
            t += blocks[i, 3 * a + 2] * x[c + 2]
        t = w[i] * t
        for a in range(3):
            c = cols[i, a]
            out[c] += blocks[i, 3 * a] * t
            out[c + 1] += blocks[i, 3 * a + 1] * t
            out[c + 2] += blocks[i, 3 * a + 2] * t


@compiled
def _add_csr_gram(data, indices, indptr, x, out):
    """``out += Jᵀ (J x)`` for the CSR matrix ``J = (data, indices, indptr)`` (unsigned indices),
    row by row in storage order: the same bits as ``J.T @ (J @ x)`` in scipy."""
    for i in range(indptr.shape[0] - 1):
        t = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            t += data[k] * x[indices[k]]
        for k in range(indptr[i], indptr[i + 1]):
            out[indices[k]] += data[k] * t


@compiled
def normal_matvec(blocks, cols, w, Kd, Ki, Kp, rho, H, damping, x):
    """The hinge finish's damped Gauss–Newton product ``y = (JᵀWJ + ρ J_KᵀJ_K + H_pull + μ I) x``
    in one call, without the temporaries of four scipy products.

    ``J`` (``blocks (k,9)``, ``cols (k,3)``, see :func:`_add_row_block_gram`), ``W = diag(w)``: the
    star-plane residuals' Jacobian and weights; ``J_K = (Kd, Ki, Kp)``: the active rows of the
    angle defects' CSR Jacobian (unsigned indices); ``H (n,3,3)``: the pull's per-vertex blocks
    (``(0,3,3)``: no pull); ``damping`` μ; ``x (3n,)``. Evaluated as
    ``(JᵀWJx + ρ (J_KᵀJ_Kx)) + Hx`` then ``+ μx``, in the order of the numpy/scipy expression it
    replaces (same bits)."""
    m = x.shape[0]
    a = np.zeros(m)
    b = np.zeros(m)
    _add_row_block_gram(blocks, cols, w, x, a)
    _add_csr_gram(Kd, Ki, Kp, x, b)
    y = np.empty(m)
    for c in range(m):
        y[c] = a[c] + rho * b[c]
    for v in range(H.shape[0]):
        for i in range(3):
            # (0 + h0 x0 + h2 x2) + (0 + h1 x1): how numpy's einsum sums this length-3 contraction
            # (two accumulators from +0, added at the end), kept so that the steps stay the same bits
            y[3 * v + i] += ((0.0 + H[v, i, 0] * x[3 * v] + H[v, i, 2] * x[3 * v + 2])
                             + (0.0 + H[v, i, 1] * x[3 * v + 1]))
    for c in range(m):
        y[c] = y[c] + damping * x[c]
    return y

@compiled
def area_normal_moments(F, N, area, n):
    """``(n,3,3)``: ``M_v = Σ_{f∋v} A_f N_f N_fᵀ / max(Σ_{f∋v} A_f, 1e-300)`` (the area-weighted
    normal second moment of :func:`pipeline.geometry.core.quantities.vertex_normal_moments`) for
    the faces ``F (m,3)`` with unit normals ``N (m,3)`` and areas ``area (m,)``. Summed corner 0
    of every face first, then corner 1, then 2, each term ``(N_a N_b) A_f`` — the order and
    rounding of that function's ``np.bincount`` sums (same bits)."""
    T = np.zeros((n, 9))
    total = np.zeros(n)
    for c in range(3):
        for f in range(F.shape[0]):
            v = F[f, c]
            for p in range(3):
                for q in range(3):
                    T[v, 3 * p + q] += (N[f, p] * N[f, q]) * area[f]
            total[v] += area[f]
    M = np.empty((n, 3, 3))
    for v in range(n):
        d = max(total[v], 1e-300)
        for p in range(3):
            for q in range(3):
                M[v, p, q] = T[v, 3 * p + q] / d
    return M


@compiled
def defect_jacobian_values(Gj, Gk, slot, nslots):
    """``(nslots,)``: the entries of the angle defects' sparse Jacobian ∂K/∂x, summed into the
    pattern slots ``slot`` of :class:`~pipeline.geometry.developable.defect.DefectJacobian`.

    ``Gj, Gk (m,3,3)``: the corner-angle gradients (C.3); corner i of face f contributes
    ∇K = −∇θ: ``Gj + Gk`` at its own vertex, ``−Gj`` and ``−Gk`` at the next two, coordinate by
    coordinate. The terms are added in the order (corner, vertex, coordinate, face) in which that
    class lists them for ``np.bincount`` (same bits)."""
    m = Gj.shape[0]
    data = np.zeros(nslots)
    e = 0
    for i in range(3):
        for which in range(3):
            for d in range(3):
                for f in range(m):
                    if which == 0:
                        val = Gj[f, i, d] + Gk[f, i, d]
                    elif which == 1:
                        val = -Gj[f, i, d]
                    else:
                        val = -Gk[f, i, d]
                    data[slot[e]] += val
                    e += 1
    return data


@compiled
def triangle_frames(X, F):
    """Per face of ``F (m,3)`` on ``X (n,3)``: ``e1 = x_b − x_a``, ``e2 = x_c − x_a`` (each
    ``(m,3)``), ``|n_f|`` clipped below at 1e-300 (``(m,)``, n_f = e1 × e2) and the unit normal
    ``N = n_f/|n_f|`` — as :func:`~.hinge.star_plane_residuals` computes them with numpy (same bits)."""
    m = F.shape[0]
    e1 = np.empty((m, 3))
    e2 = np.empty((m, 3))
    N = np.empty((m, 3))
    length = np.empty(m)
    for f in range(m):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        for d in range(3):
            e1[f, d] = X[b, d] - X[a, d]
            e2[f, d] = X[c, d] - X[a, d]
        n0 = e1[f, 1] * e2[f, 2] - e1[f, 2] * e2[f, 1]
        n1 = e1[f, 2] * e2[f, 0] - e1[f, 0] * e2[f, 2]
        n2 = e1[f, 0] * e2[f, 1] - e1[f, 1] * e2[f, 0]
        s = max(math.sqrt(n0 * n0 + n1 * n1 + n2 * n2), 1e-300)
        length[f] = s
        N[f, 0], N[f, 1], N[f, 2] = n0 / s, n1 / s, n2 / s
    return e1, e2, N, length


@compiled
def star_plane_rows(F, active, U, e1, e2, N, length):
    """The rows of the hinge residuals r_vf = u_v·N_f of :func:`~.hinge.star_plane_residuals`, one
    per corner (f, v) of ``F (m,3)`` (in ``F.ravel()`` order) whose vertex is ``active (n,)``.

    Inputs: the poles ``U (n,3)`` and the face frames of :func:`triangle_frames`. Returns ``r (k,)``,
    ``w (k,)`` = A_f / Σ_{St(v)} A (A_f = ½|n_f|), ``blocks (k,9)`` = (∇_a r, ∇_b r, ∇_c r) with
    g = (u − r N_f)/|n_f|, ∇_b r = e2 × g, ∇_c r = g × e1, ∇_a r = −(∇_b r + ∇_c r), and
    ``cols (k,3)`` = 3 F[f] (unsigned; the first column of each vertex's coordinates). The sums are
    those of the numpy code (``np.einsum`` sums u·N as (0 + u₀N₀ + u₂N₂) + (0 + u₁N₁); same bits)."""
    m, n = F.shape[0], active.shape[0]
    star_area = np.zeros(n)
    k = 0
    for f in range(m):
        for c in range(3):
            star_area[F[f, c]] += 0.5 * length[f]
            if active[F[f, c]]:
                k += 1
    r = np.empty(k)
    w = np.empty(k)
    blocks = np.empty((k, 9))
    cols = np.empty((k, 3), dtype=np.uint64)
    g = np.empty(3)
    i = 0
    for f in range(m):
        for c in range(3):
            v = F[f, c]
            if not active[v]:
                continue
            ri = (0.0 + U[v, 0] * N[f, 0] + U[v, 2] * N[f, 2]) + (0.0 + U[v, 1] * N[f, 1])
            r[i] = ri
            w[i] = (0.5 * length[f]) / max(star_area[v], 1e-300)
            for d in range(3):
                g[d] = (U[v, d] - ri * N[f, d]) / length[f]
            gb0 = e2[f, 1] * g[2] - e2[f, 2] * g[1]
            gb1 = e2[f, 2] * g[0] - e2[f, 0] * g[2]
            gb2 = e2[f, 0] * g[1] - e2[f, 1] * g[0]
            gc0 = g[1] * e1[f, 2] - g[2] * e1[f, 1]
            gc1 = g[2] * e1[f, 0] - g[0] * e1[f, 2]
            gc2 = g[0] * e1[f, 1] - g[1] * e1[f, 0]
            blocks[i, 0], blocks[i, 1], blocks[i, 2] = -(gb0 + gc0), -(gb1 + gc1), -(gb2 + gc2)
            blocks[i, 3], blocks[i, 4], blocks[i, 5] = gb0, gb1, gb2
            blocks[i, 6], blocks[i, 7], blocks[i, 8] = gc0, gc1, gc2
            for a in range(3):
                cols[i, a] = 3 * F[f, a]
            i += 1
    return r, w, blocks, cols


@compiled
def corner_angle_gradient_blocks(X, F):
    """The corner-angle gradients (C.3) ``(Gj, Gk)``, each ``(m,3,3)``, of
    :func:`pipeline.geometry.developable.defect.corner_angle_gradients`:
    ``Gj[f,i] = −N × (x_j − x_i)/|x_j − x_i|²``, ``Gk[f,i] = N × (x_k − x_i)/|x_k − x_i|²`` (j = i+1,
    k = i+2 mod 3; N the unit face normal, 0 on a zero-area face), with that function's numpy
    sums and products (same bits)."""
    m = F.shape[0]
    Gj = np.empty((m, 3, 3))
    Gk = np.empty((m, 3, 3))
    P = np.empty((3, 3))
    Nf = np.empty(3)
    for f in range(m):
        for i in range(3):
            for d in range(3):
                P[i, d] = X[F[f, i], d]
        u0, u1, u2 = P[1, 0] - P[0, 0], P[1, 1] - P[0, 1], P[1, 2] - P[0, 2]
        v0, v1, v2 = P[2, 0] - P[0, 0], P[2, 1] - P[0, 1], P[2, 2] - P[0, 2]
        n0, n1, n2 = u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0
        s = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        if s > 0:
            Nf[0], Nf[1], Nf[2] = n0 / s, n1 / s, n2 / s
        else:
            Nf[0] = Nf[1] = Nf[2] = 0.0
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            a0, a1, a2 = P[j, 0] - P[i, 0], P[j, 1] - P[i, 1], P[j, 2] - P[i, 2]
            b0, b1, b2 = P[k, 0] - P[i, 0], P[k, 1] - P[i, 1], P[k, 2] - P[i, 2]
            la = a0 * a0 + a1 * a1 + a2 * a2
            lb = b0 * b0 + b1 * b1 + b2 * b2
            Gj[f, i, 0] = -(Nf[1] * a2 - Nf[2] * a1) / la
            Gj[f, i, 1] = -(Nf[2] * a0 - Nf[0] * a2) / la
            Gj[f, i, 2] = -(Nf[0] * a1 - Nf[1] * a0) / la
            Gk[f, i, 0] = (Nf[1] * b2 - Nf[2] * b1) / lb
            Gk[f, i, 1] = (Nf[2] * b0 - Nf[0] * b2) / lb
            Gk[f, i, 2] = (Nf[0] * b1 - Nf[1] * b0) / lb
    return Gj, Gk


@compiled
def weighted_column_sums_of_squares(data, indices, indptr, w, ncols):
    """``(ncols,)``: Σ_r w_r J_rc² for the CSR matrix ``J = (data, indices, indptr)`` and row
    weights ``w`` (empty: all ones), the diagonal of JᵀWJ; each term ``J_rc² · w_r``, added in
    storage order (as ``np.bincount(indices, weights=data**2 * np.repeat(w, row_lengths))``; same
    bits)."""
    out = np.zeros(ncols)
    weighted = w.shape[0] > 0
    for i in range(indptr.shape[0] - 1):
        for k in range(indptr[i], indptr[i + 1]):
            sq = data[k] * data[k]
            if weighted:
                sq = sq * w[i]
            out[indices[k]] += sq
    return out


@compiled
def corner_sin_cos(X, F):
    """``(s, c)``, each ``(m,3)``: ``|u × w|`` and ``u · w`` for the edges ``u, w`` leaving corner i
    of each face (towards corners i+1 and i+2), the arguments of the corner angles
    θ = atan2(s, c) of :func:`pipeline.geometry.core.quantities.corner_angles`, with the sums of its
    numpy code (``|·|`` as ``row_norms``, ``u · w`` as ``np.einsum`` sums it: two accumulators
    from +0, (0 + u₀w₀ + u₂w₂) + (0 + u₁w₁), which also gives +0, not −0, for a zero-length edge;
    same bits). The arctangent stays in numpy (numba's ``atan2`` rounds differently)."""
    m = F.shape[0]
    s = np.empty((m, 3))
    c = np.empty((m, 3))
    for f in range(m):
        for i in range(3):
            p, q, r = F[f, i], F[f, (i + 1) % 3], F[f, (i + 2) % 3]
            u0, u1, u2 = X[q, 0] - X[p, 0], X[q, 1] - X[p, 1], X[q, 2] - X[p, 2]
            w0, w1, w2 = X[r, 0] - X[p, 0], X[r, 1] - X[p, 1], X[r, 2] - X[p, 2]
            n0, n1, n2 = u1 * w2 - u2 * w1, u2 * w0 - u0 * w2, u0 * w1 - u1 * w0
            s[f, i] = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            c[f, i] = (0.0 + u0 * w0 + u2 * w2) + (0.0 + u1 * w1)   # einsum's sums, from +0
    return s, c
