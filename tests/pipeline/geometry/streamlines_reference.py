"""The per-step numpy tracer that :func:`pipeline.geometry.rulings.tracing.trace_streamlines` replaced
with a compiled per-trace loop: kept as an independent reference for the tests (all live traces advance
one face per numpy step)."""

import numpy as np

from pipeline.geometry.rulings.tracing import MeshFrame, Streamlines


def _enter_neighbour(F: np.ndarray, f: np.ndarray, g: np.ndarray, exit_corner: np.ndarray, b: np.ndarray):
    """Barycentric coordinates in face ``g`` of points on the edge shared with face ``f`` (the edge
    opposite corner ``exit_corner`` of ``f``, coordinates ``b`` in ``f``), and the corner of ``g``
    opposite that edge."""
    rows = np.arange(len(f))
    Fg = F[g]
    bg = np.zeros((len(f), 3))
    shared = np.zeros((len(f), 3), dtype=bool)
    for j in (1, 2):
        c = (exit_corner + j) % 3
        hit = Fg == F[f, c][:, None]
        bg += hit * b[rows, c][:, None]
        shared |= hit
    return bg, np.argmin(shared, axis=1)


def _unfold_heading(frame: MeshFrame, f: np.ndarray, g: np.ndarray, exit_corner: np.ndarray, d: np.ndarray):
    """Carry headings ``d`` (in the planes of faces ``f``) across the edge opposite ``exit_corner`` into
    faces ``g``: the component along the edge is kept, the crossing component is turned into the plane
    of ``g`` (the hinge rotation that unfolds the two faces into one plane)."""
    E, W = frame.hinges                 # unit edge and in-plane normal into g (``g = adj[f, exit_corner]``)
    e, w = E[f, exit_corner], W[f, exit_corner]
    along = np.einsum("ij,ij->i", d, e)
    across = np.linalg.norm(d - along[:, None] * e, axis=1)
    out = along[:, None] * e + across[:, None] * w
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def trace_streamlines_numpy(frame: MeshFrame, field: np.ndarray | None, allowed: np.ndarray, faces0: np.ndarray,
                            bary0: np.ndarray, dir0: np.ndarray, max_turn: float = np.radians(25.0),
                            max_length: float = np.inf, max_steps: int = 5000) -> Streamlines:
    """:func:`pipeline.geometry.rulings.tracing.trace_streamlines` (same arguments, same result) with
    every live trace advanced by one face per numpy step: the loop runs over steps, never over traces."""
    F, X, G, adj = frame.F, frame.X, frame.G, frame.adj
    f = np.asarray(faces0, np.int64).copy()
    b = np.asarray(bary0, float).copy()
    d = np.asarray(dir0, float).copy()
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    nt = len(f)
    pos = np.einsum("ti,tij->tj", b, X[f])
    pts, moved_hist, face_hist = [pos.copy()], [], []
    alive = np.ones(nt, dtype=bool)
    reason = np.full(nt, 3, dtype=np.int8)
    length = np.zeros(nt)
    entry = np.full(nt, -1, dtype=np.int64)          # corner of f opposite the edge we came in through
    cos_turn = np.cos(max_turn)
    for _ in range(max_steps):
        live = np.flatnonzero(alive)
        if not len(live):
            break
        k = np.arange(len(live))
        fl, bl, dl, el = f[live], b[live], d[live], entry[live]
        if field is None:
            dn = dl
            turned = np.zeros(len(live), dtype=bool)
        else:
            r = field[fl]
            dn = np.where((np.einsum("ij,ij->i", r, dl) < 0)[:, None], -r, r)
            turned = np.einsum("ij,ij->i", dn, dl) < cos_turn
        rate = np.einsum("tij,tj->ti", G[fl], dn)
        if field is not None:      # (a geodesic's heading never points back through its entry edge)
            ec = np.maximum(el, 0)
            back = (el >= 0) & (rate[k, ec] < 0) & (bl[k, ec] < 1e-12)
            if back.any():
                dn[back] = dl[back]
                rate[back] = np.einsum("tij,tj->ti", G[fl[back]], dn[back])
                turned[back] = False
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = np.where(rate < -1e-300, -bl / rate, np.inf)
        if field is not None:
            tt[back, ec[back]] = np.inf               # never straight back out through the entry edge
        ex = np.argmin(tt, axis=1)
        t = tt[k, ex]
        stop = turned | ~np.isfinite(t)
        t = np.where(stop, 0.0, np.maximum(t, 0.0))
        nb = np.clip(bl + t[:, None] * rate, 0.0, None)
        nb[k, ex] = 0.0
        nb /= np.maximum(nb.sum(axis=1, keepdims=True), 1e-300)
        reason[live[stop]] = 2
        alive[live[stop]] = False
        mv = ~stop
        sel = live[mv]
        moved = np.zeros(nt, dtype=bool)
        moved[sel] = True
        step_face = np.full(nt, -1, dtype=np.int64)
        step_face[sel] = fl[mv]
        pos = pos.copy()
        pos[sel] = np.einsum("ti,tij->tj", nb[mv], X[fl[mv]])
        length[sel] += t[mv] * np.linalg.norm(dn[mv], axis=1)
        d[sel] = dn[mv]
        pts.append(pos)
        moved_hist.append(moved)
        face_hist.append(step_face)
        # cross into the neighbour across the exit edge
        g = adj[fl[mv], ex[mv]]
        fail = np.where(g < 0, 0, np.where(~allowed[np.maximum(g, 0)], 1, np.where(length[sel] >= max_length, 3, -1)))
        reason[sel[fail >= 0]] = fail[fail >= 0]
        alive[sel[fail >= 0]] = False
        go = fail < 0
        if go.any():
            bg, ent = _enter_neighbour(F, fl[mv][go], g[go], ex[mv][go], nb[mv][go])
            ss = sel[go]
            if field is None:
                d[ss] = _unfold_heading(frame, fl[mv][go], g[go], ex[mv][go], d[ss])
            f[ss], b[ss], entry[ss] = g[go], bg, ent
    P = np.stack(pts, axis=1)                         # (nt, steps+1, 3)
    M = np.concatenate([np.ones((nt, 1), bool), np.stack(moved_hist, axis=1)], axis=1) if moved_hist \
        else np.ones((nt, 1), bool)
    FH = np.stack(face_hist, axis=1) if face_hist else np.zeros((nt, 0), np.int64)
    ptr = np.concatenate([[0], np.cumsum(M.sum(axis=1))]).astype(np.int64)
    return Streamlines(ptr=ptr, points=P[M], faces=FH[M[:, 1:]], reason=reason, end_face=f.copy())
