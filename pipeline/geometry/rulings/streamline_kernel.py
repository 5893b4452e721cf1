"""Compiled face-walking loop of :func:`pipeline.geometry.rulings.tracing.trace_streamlines`.

One trace at a time (numba): a point at barycentric coordinates ``b`` of face ``f`` moves along a
heading until a barycentric coordinate reaches zero, ``t = min_i −b_i / (∇λ_i·d)`` over the
``∇λ_i·d < 0``, and continues in the face across that edge.  The heading is the line field of the face
(signed like the current heading), or, without a field, the current heading unfolded across each edge
(straightest geodesics, Polthier & Schmies 1998).  Rules and stop reasons: ``trace_streamlines``.
The tracer calls this a few thousand times per mesh with a few dozen traces each, so a per-step loop
in numpy spent most of its time on array overhead; a trace's steps are sequential by nature.
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.geometry.core.compiled import compiled


@compiled
def _grow(P, S, n):
    """``P (cap,3)`` and ``S (cap,)`` with room for ``n`` rows (capacity doubled when full)."""
    if n < P.shape[0]:
        return P, S
    P2 = np.empty((2 * P.shape[0], 3))
    S2 = np.empty(2 * S.shape[0], np.int64)
    P2[:P.shape[0]] = P
    S2[:S.shape[0]] = S
    return P2, S2


@compiled
def walk_faces(F, X, G, adj, E, W, field, use_field, allowed, f0, b0, d0, cos_turn, max_length, max_steps):
    """Trace every seed ``(f0[t], b0[t], d0[t])`` over the faces (module docstring).

    ``F (m,3)``, corner positions ``X (m,3,3)``, barycentric gradients ``G (m,3,3)``, adjacency
    ``adj (m,3)``, hinge frames ``E, W (m,3,3)`` (used without a field), line ``field (m,3)`` (used when
    ``use_field``), ``allowed (m,)``.  Returns ``ptr (nt+1,)``, ``points (p,3)`` (each trace's seed and
    one point per face crossed), ``faces`` (the face of each segment, trace ``t``'s at
    ``ptr[t] - t`` onwards), ``reason (nt,)`` (0 boundary, 1 left the allowed faces, 2 turned or no exit,
    3 step or length limit) and ``end_face (nt,)``."""
    nt = f0.shape[0]
    P = np.empty((max(64, 8 * nt), 3))
    S = np.empty(max(64, 8 * nt), np.int64)
    ptr = np.zeros(nt + 1, np.int64)
    reason = np.full(nt, 3, np.int8)
    end_face = np.empty(nt, np.int64)
    n_pts, n_seg = 0, 0
    b, nb, bg = np.empty(3), np.empty(3), np.empty(3)
    d, dn, rate, tt = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for t in range(nt):
        f = f0[t]
        nrm = max(math.sqrt(d0[t, 0] ** 2 + d0[t, 1] ** 2 + d0[t, 2] ** 2), 1e-300)
        for i in range(3):
            b[i] = b0[t, i]
            d[i] = d0[t, i] / nrm
        P, S = _grow(P, S, n_pts + 1)
        for j in range(3):
            P[n_pts, j] = b[0] * X[f, 0, j] + b[1] * X[f, 1, j] + b[2] * X[f, 2, j]
        n_pts += 1
        length = 0.0
        entry = -1
        for _ in range(max_steps):
            turned = False
            if use_field:
                dot = field[f, 0] * d[0] + field[f, 1] * d[1] + field[f, 2] * d[2]
                sg = -1.0 if dot < 0 else 1.0
                for j in range(3):
                    dn[j] = sg * field[f, j]
                turned = dn[0] * d[0] + dn[1] * d[1] + dn[2] * d[2] < cos_turn
            else:
                for j in range(3):
                    dn[j] = d[j]
            for i in range(3):
                rate[i] = G[f, i, 0] * dn[0] + G[f, i, 1] * dn[1] + G[f, i, 2] * dn[2]
            back = False
            ec = max(entry, 0)
            if use_field and entry >= 0 and rate[ec] < 0 and b[ec] < 1e-12:
                # the field points straight back through the entry edge: keep the heading this step
                back = True
                for j in range(3):
                    dn[j] = d[j]
                for i in range(3):
                    rate[i] = G[f, i, 0] * dn[0] + G[f, i, 1] * dn[1] + G[f, i, 2] * dn[2]
                turned = False
            for i in range(3):
                tt[i] = -b[i] / rate[i] if rate[i] < -1e-300 else np.inf
            if back:
                tt[ec] = np.inf
            ex = 0
            for i in range(1, 3):
                if tt[i] < tt[ex]:
                    ex = i
            step = tt[ex]
            if turned or not np.isfinite(step):
                reason[t] = 2
                break
            step = max(step, 0.0)
            for i in range(3):
                nb[i] = max(b[i] + step * rate[i], 0.0)
            nb[ex] = 0.0
            s = max(nb[0] + nb[1] + nb[2], 1e-300)
            for i in range(3):
                nb[i] /= s
            P, S = _grow(P, S, n_pts + 1)
            for j in range(3):
                P[n_pts, j] = nb[0] * X[f, 0, j] + nb[1] * X[f, 1, j] + nb[2] * X[f, 2, j]
            S[n_seg] = f
            n_pts += 1
            n_seg += 1
            length += step * math.sqrt(dn[0] ** 2 + dn[1] ** 2 + dn[2] ** 2)
            for j in range(3):
                d[j] = dn[j]
            g = adj[f, ex]
            if g < 0:
                reason[t] = 0
                break
            if not allowed[g]:
                reason[t] = 1
                break
            if length >= max_length:
                reason[t] = 3
                break
            # barycentric coordinates in g of the exit point, and g's corner opposite the shared edge
            v1, v2 = F[f, (ex + 1) % 3], F[f, (ex + 2) % 3]
            ent = -1
            for q in range(3):
                bg[q] = 0.0
                if F[g, q] == v1:
                    bg[q] += nb[(ex + 1) % 3]
                elif F[g, q] == v2:
                    bg[q] += nb[(ex + 2) % 3]
                elif ent < 0:
                    ent = q
            if not use_field:
                # unfold the heading about the edge: keep its part along the edge, turn the rest into g
                along = d[0] * E[f, ex, 0] + d[1] * E[f, ex, 1] + d[2] * E[f, ex, 2]
                r0 = d[0] - along * E[f, ex, 0]
                r1 = d[1] - along * E[f, ex, 1]
                r2 = d[2] - along * E[f, ex, 2]
                across = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
                for j in range(3):
                    d[j] = along * E[f, ex, j] + across * W[f, ex, j]
                nrm = max(math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2), 1e-300)
                for j in range(3):
                    d[j] /= nrm
            f = g
            for i in range(3):
                b[i] = bg[i]
            entry = max(ent, 0)
        end_face[t] = f
        ptr[t + 1] = n_pts
    return ptr, P[:n_pts].copy(), S[:n_seg].copy(), reason, end_face
