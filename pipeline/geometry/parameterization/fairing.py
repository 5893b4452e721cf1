"""Fairing the outlines of a flattened cut net (flatten step 8): corner fans handed across the seams
between pieces (:func:`fair_outlines`), then seam vertices relaxed along the surface (:func:`fair_positions`).

Where a seam between two pieces A and B runs as a zigzag edge path, the path bends at a vertex b
by ``t_A(b) = π − Σ_A(b)`` on A's side (``Σ_A`` the 3-D angle sum of A's faces at b; for an
isometric flattening this is the turn of A's outline in the plane) and by ``t_B(b) = π − Σ_B(b)`` on
B's side. A *tooth* is a vertex where A juts out, ``t_A(b) > 0``: the fan of A's faces at b (one to
``max_fan`` faces, between the seam edges a–b and b–c) can be handed to B. Then b becomes an interior
vertex of B and the seam runs along the fan's far edges ``a = l_0, l_1, …, l_k = c`` instead; the
surface itself (vertex positions, faces) is unchanged, only which piece a face belongs to. A
two-face fan ``(a, b, l), (l, b, c)`` that is nearly flat along b–l may be flipped to ``(a, b, c),
(a, c, l)`` first, so the seam runs a→c with no new vertex on it (the surface moves by about
``|b − l|·sin(fold)/2`` there).

:func:`tooth_moves` lists the teeth whose move lowers the summed outline turn
``Σ |t|`` over both pieces' copies of a, b, c and the l_i (computed from 3-D angle sums, so the
turn at a vertex that stays on the seam changes by the fan angles handed over), and :func:`fair_outlines`
applies non-overlapping ones in batches on a sub-state of the pieces they touch, keeping a batch only
when those pieces re-flatten overlap-free within the stretch limit (a batch that fails is halved).
A tooth is moved only where

* b is not a cone, ``|K(b)| ≤ cone_tolerance`` (a cone must stay on the cut, or the flattening
  distorts around it), not on the mesh boundary and not a junction (two copies only),
* the fan's inner vertices l_1..l_{k−1} are interior vertices of A (so both pieces stay disks), A
  keeps at least ``min_faces`` faces,
* the two seam edges a–b and b–c that get welded fold by at most ``max_fold_deg`` (a crease stays a
  seam rather than becoming a fold inside a piece),
* no vertex copy on the cut opens beyond a full turn (:data:`FULL_TURN`).

:func:`relax_moves` / :func:`fair_positions` then move every other seam vertex half way to the
midpoint of its two seam neighbours, on a face of its old star, where that makes no cone inside a
piece and keeps the new faces within a given distance of the old ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.geometry.core.distance import closest_points_on_triangles
from pipeline.geometry.core.quantities import corner_angles, face_normals
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.parameterization.flatstate import CutState
from pipeline.geometry.parameterization.overlap import piece_overlap

FULL_TURN = 2 * np.pi - 1e-3
"""Largest angle sum (rad) a moved fan or relaxed vertex may leave a vertex copy on the cut with: a copy
whose plane angle exceeds 2π gets clamped by BFF, and its outline touches itself there."""

__all__ = ["FULL_TURN", "Tooth", "outline_turns_3d", "tooth_moves", "apply_flips", "apply_moves", "fair_outlines",
           "relax_moves", "fair_positions"]


class DirectedEdges:
    """The face holding each directed edge ``(u, v)`` of ``F`` (piece on the left), looked up by
    ``(u, v) in edges`` and ``edges.get((u, v))`` (None when absent): sorted keys ``u·n + v``."""

    def __init__(self, F, n: int):
        keys = np.concatenate([F[:, 0] * n + F[:, 1], F[:, 1] * n + F[:, 2], F[:, 2] * n + F[:, 0]])
        owner = np.tile(np.arange(len(F)), 3)
        order = np.argsort(keys)
        self.keys, self.owner, self.n = keys[order], owner[order], n

    def get(self, uv):
        k = uv[0] * self.n + uv[1]
        i = int(np.searchsorted(self.keys, k))
        return int(self.owner[i]) if i < len(self.keys) and self.keys[i] == k else None

    def __contains__(self, uv) -> bool:
        return self.get(uv) is not None

    def __getitem__(self, uv) -> int:
        f = self.get(uv)
        if f is None:
            raise KeyError(uv)
        return f


@dataclass(frozen=True)
class Tooth:
    """A fan of piece ``piece_from``'s faces at the seam vertex copy ``b`` (state numbering) that can
    go to ``piece_to``: ``faces`` the fan (indices into F, in order from edge a–b to edge b–c),
    ``link`` the source (developed) vertices ``l_0 = a, …, l_k = c`` of the fan's far edges,
    ``weld`` (3,2) the vertex pairs (A copy, B copy) of a, b, c, ``gain`` the drop of Σ|turn| (rad);
    ``flip`` ``(f0, f1, (a, b, c), (a, c, l))`` when the two-face fan ``(a, b, l), (l, b, c)`` is first
    re-triangulated by flipping its inner edge b–l (then ``faces`` is ``(f0,)`` and ``link`` a, c)."""

    b: int
    piece_from: int
    piece_to: int
    faces: tuple
    link: tuple
    weld: tuple
    gain: float
    flip: tuple | None = None


def outline_turns_3d(V, F, lay) -> np.ndarray:
    """(nb,) turn ``π − Σ`` (rad) at ``bedges[r, 0]`` of every boundary row of ``lay``, ``Σ`` the 3-D
    angle sum of that vertex copy's faces (each cut vertex belongs to one piece; an isometric flattening
    turns its outline by exactly this there)."""
    sums = np.bincount(F.ravel(), weights=corner_angles(V, F).ravel(), minlength=len(V))
    return np.pi - sums[lay.bedges[:, 0]]


def _fan(F, corner_of, b, a, c, limit):
    """The fan of vertex ``b`` from its boundary edge a→b round to its boundary edge b→c: ``(faces,
    link)`` with ``link`` the far vertices ``a, l_1, …, c``, or None when it has more than ``limit``
    faces. ``corner_of`` (:class:`DirectedEdges`) gives the face holding a directed edge ``(u, v)``."""
    faces, link = [], [a]
    u = a
    for _ in range(limit):
        f = corner_of.get((u, b))          # the face with directed edge u → b (piece on the left)
        if f is None:
            return None
        i = int(np.flatnonzero(F[f] == b)[0])
        w = int(F[f][(i + 1) % 3])          # the face is (u, b, w) in cyclic order
        faces.append(f)
        link.append(w)
        if w == c:
            return faces, link
        u = w
    return None


def tooth_moves(state: CutState, lay, cone_tolerance: float, max_fold_deg: float, max_fan: int = 2,
                min_faces: int = 1, min_gain: float = np.deg2rad(1.0), flip_max_deg: float = 0.0,
                min_angle_deg: float = 10.0) -> list:
    """The teeth of the net (see the module docstring) whose move lowers Σ|turn| by more than
    ``min_gain`` (rad), best first, pairwise disjoint (no two share a face or a seam vertex, so their
    gains add up). Loops over the boundary rows (a few thousand) in Python: each candidate needs its
    fan walked, which has no vectorised form; candidates are filtered vectorised first."""
    V, F, src = state.V, state.F, state.src
    n = len(V)
    be, prt, bp = lay.bedges, lay.partner, lay.bpiece
    nb = len(be)
    if nb == 0:
        return []
    P = lay.n_pieces
    nxt = np.arange(nb) + 1
    prv = np.arange(nb) - 1
    nxt[lay.offsets[1:P + 1] - 1] = lay.offsets[:P]
    prv[lay.offsets[:P]] = lay.offsets[1:P + 1] - 1
    ang = corner_angles(V, F)
    sums = np.bincount(F.ravel(), weights=ang.ravel(), minlength=n)
    turn = np.pi - sums
    copies = np.bincount(src, minlength=int(src.max()) + 1)
    # |angle defect| of the developed (welded) vertices: 2π minus the angle sum over all their copies
    Fw = src[F]
    nw = int(src.max()) + 1
    wsum = np.bincount(Fw.ravel(), weights=ang.ravel(), minlength=nw)
    on_mesh_bd = np.zeros(nw, dtype=bool)
    on_mesh_bd[src[be[prt < 0].ravel()]] = True
    Kw = np.abs(2 * np.pi - wsum)
    q_in, q_out = prt[prv], prt
    cand = ((q_in >= 0) & (q_out >= 0) & (turn[be[:, 0]] > min_gain))
    cand &= np.where(q_out >= 0, bp[np.maximum(q_out, 0)], -1) == np.where(q_in >= 0, bp[np.maximum(q_in, 0)], -2)
    cand &= np.where(q_out >= 0, bp[np.maximum(q_out, 0)], -1) != bp
    sb = src[be[:, 0]]
    cand &= (copies[sb] == 2) & ~on_mesh_bd[sb] & (Kw[sb] <= cone_tolerance)
    # B's copy of b must be one vertex: end of B's row q_out == start of B's row q_in
    cand &= be[np.maximum(q_out, 0), 1] == be[np.maximum(q_in, 0), 0]
    rows = np.flatnonzero(cand)
    if len(rows) == 0:
        return []
    corner_of = DirectedEdges(F, n)
    bmask = np.zeros(n, dtype=bool)
    bmask[be[:, 0]] = True
    sizes = np.bincount(lay.piece, minlength=P)
    N = face_normals(V, F)
    cos_lim = np.cos(np.deg2rad(max_fold_deg))
    out = []
    for r in rows.tolist():
        b, c = int(be[r, 0]), int(be[r, 1])
        a = int(be[prv[r], 0])
        A, B = int(bp[r]), int(bp[q_out[r]])
        fan = _fan(F, corner_of, b, a, c, max_fan)
        if fan is None:
            continue
        faces, link = fan
        if sizes[A] - len(faces) < min_faces or any(bmask[v] for v in link[1:-1]):
            continue
        # fold across the welded edges a–b and b–c (A's fan faces against B's faces there)
        qa, qc = int(q_in[r]), int(q_out[r])          # B's rows (b_B, a_B) and (c_B, b_B)
        fb_a = corner_of[(int(be[qa, 0]), int(be[qa, 1]))]
        fb_c = corner_of[(int(be[qc, 0]), int(be[qc, 1]))]
        if N[faces[0]] @ N[fb_a] < cos_lim or N[faces[-1]] @ N[fb_c] < cos_lim:
            continue
        # k = 1: the far edge a–c must be interior to A (else A would be the single face)
        if len(faces) == 1 and (a, c) not in corner_of:
            continue
        a_B, b_B, c_B = int(be[qa, 1]), int(be[qa, 0]), int(be[qc, 0])
        fan_ang = np.zeros(len(link))
        for j, f in enumerate(faces):                   # fan angles at each link vertex
            for v_i, idx in ((link[j], j), (link[j + 1], j + 1)):
                fan_ang[idx] += ang[f][int(np.flatnonzero(F[f] == v_i)[0])]
        if max(sums[a_B] + fan_ang[0], sums[c_B] + fan_ang[-1]) > FULL_TURN:
            continue            # B would open beyond a full turn at a or c (BFF clamps it)
        before = abs(turn[b]) + abs(turn[b_B]) + abs(turn[a]) + abs(turn[a_B]) + abs(turn[c]) + abs(turn[c_B])
        after = (abs(turn[a] + fan_ang[0]) + abs(turn[a_B] - fan_ang[0]) + abs(turn[c] + fan_ang[-1])
                 + abs(turn[c_B] - fan_ang[-1]))
        for j in range(1, len(link) - 1):
            v = link[j]
            after += abs(np.pi - (sums[v] - fan_ang[j])) + abs(np.pi - fan_ang[j])
        gain = before - after
        weld = ((a, a_B), (b, b_B), (c, c_B))
        if gain > min_gain:
            out.append(Tooth(b=b, piece_from=A, piece_to=B, faces=tuple(faces), link=tuple(int(src[v]) for v in link),
                             weld=weld, gain=float(gain)))
        if len(faces) == 2 and flip_max_deg > 0:
            t = _flipped_tooth(V, F, N, ang, sums, turn, faces, link, b, b_B, a_B, c_B, weld, corner_of,
                               flip_max_deg, min_angle_deg, cone_tolerance, before)
            if t is not None and t[0] > max(gain, min_gain):
                out.append(Tooth(b=b, piece_from=A, piece_to=B, faces=(faces[0],), link=(int(src[a]), int(src[c])),
                                 weld=weld, gain=float(t[0]), flip=t[1]))
    out.sort(key=lambda t: -t.gain)
    used_f, used_v, chosen = set(), set(), []
    for t in out:
        vs = set(t.link) | {int(src[t.b])}
        if used_f.intersection(t.faces) or used_v.intersection(vs):
            continue
        used_f.update(t.faces)
        used_v.update(vs)
        chosen.append(t)
    return chosen


def _flipped_tooth(V, F, N, ang, sums, turn, faces, link, b, b_B, a_B, c_B, weld, corner_of, flip_max_deg,
                   min_angle_deg, cone_tolerance, before):
    """The flip variant of a two-face tooth ``(a, b, l), (l, b, c)``: flip b–l to a–c, then hand the
    face ``(a, b, c)`` over, so the seam runs a→c with no new vertex on it. Only where the two faces
    fold by at most ``flip_max_deg`` along b–l (the flip moves the surface by about
    ``|b−l|·sin(fold)/2`` there), the new faces keep every angle ≥ ``min_angle_deg`` and face the same
    way, a–c is not an edge yet, and b (then interior to B) and l keep ``|K| ≤ cone_tolerance``.
    Returns ``(gain, flip)`` or None."""
    a, l, c = link
    f0, f1 = faces
    if N[f0] @ N[f1] < np.cos(np.deg2rad(flip_max_deg)) or (a, c) in corner_of or (c, a) in corner_of:
        return None
    tri = np.array([[a, b, c], [a, c, l]])
    new_ang = corner_angles(V, tri)
    if new_ang.min() < np.deg2rad(min_angle_deg):
        return None
    Nn = face_normals(V, tri)
    if Nn[0] @ N[f0] <= 0 or Nn[1] @ N[f1] <= 0 or Nn[0] @ N[f1] <= 0 or Nn[1] @ N[f0] <= 0:
        return None
    at = lambda f, v: ang[f][int(np.flatnonzero(F[f] == v)[0])]
    # angle sums after the flip and the hand-over (A keeps (a, c, l), B gets (a, b, c))
    sA_a = sums[a] - at(f0, a) + new_ang[1, 0]
    sA_c = sums[c] - at(f1, c) + new_ang[1, 1]
    sB_a, sB_c = sums[a_B] + new_ang[0, 0], sums[c_B] + new_ang[0, 2]
    K_b = 2 * np.pi - (sums[b_B] + new_ang[0, 1])
    K_l = 2 * np.pi - (sums[l] - at(f0, l) - at(f1, l) + new_ang[1, 2])
    if abs(K_b) > cone_tolerance or abs(K_l) > cone_tolerance or max(sA_a, sA_c, sB_a, sB_c) > FULL_TURN:
        return None
    after = abs(np.pi - sA_a) + abs(np.pi - sB_a) + abs(np.pi - sA_c) + abs(np.pi - sB_c)
    return before - after, (int(f0), int(f1), (int(a), int(b), int(c)), (int(a), int(c), int(l)))


def apply_flips(state: CutState, moves) -> None:
    """Re-triangulate the two-face fans of the moves that have a flip (:class:`Tooth`): faces ``f0, f1``
    become ``(a, b, c), (a, c, l)``; positions are unchanged, the faces' pieces become dirty."""
    flips = [t.flip for t in moves if t.flip is not None]
    if not flips:
        return
    F = state.F.copy()
    mask = np.zeros(len(state.origin), dtype=bool)
    for f0, f1, t0, t1 in flips:
        F[f0], F[f1] = t0, t1
        mask[list(t0) + [t1[2]]] = True
    state.F = F
    state._touch(mask)


def apply_moves(state: CutState, moves) -> None:
    """Hand each tooth's fan to the other piece: weld the copies of its seam vertices a, b, c, then cut
    along the fan's far edges (given by their developed vertices, unique among interior edges)."""
    if not moves:
        return
    apply_flips(state, moves)
    src_before = state.src
    pairs = np.array([p for t in moves for p in t.weld], dtype=np.int64)
    state.weld(pairs)
    src = state.src
    E, fe = unique_edges(state.F)
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    nw = int(src_before.max()) + 1
    ek = np.minimum(src[E[:, 0]], src[E[:, 1]]) * nw + np.maximum(src[E[:, 0]], src[E[:, 1]])
    want = np.array([min(u, v) * nw + max(u, v) for t in moves for u, v in zip(t.link[:-1], t.link[1:])],
                    dtype=np.int64)
    mask = np.isin(ek, want) & (cnt == 2)
    state.split(mask, E, fe)


def _pieces_ok(sub: CutState, stretch_limit: float | None, tol: float) -> bool:
    """Whether every piece of ``sub`` re-flattened since its extraction is overlap-free (and, with a
    limit, within ``stretch_limit``)."""
    slay = sub.layout
    touched = np.unique(slay.piece[sub.touched]).tolist()
    if stretch_limit is not None and len(touched) and sub.stretch[sub.touched].max() > stretch_limit:
        return False
    for q in touched:
        ov = piece_overlap(sub.uv, sub.F[slay.piece == q], slay.loops[q])
        if ov["overlap_area"] > tol * ov["area"] or len(ov["flipped"]):
            return False
    return True


def _try_batch(state: CutState, moves, stretch_limit, tol) -> int:
    """Apply ``moves`` on a sub-state of the pieces they touch and their neighbours; splice it back when
    those pieces re-flatten fine, else halve the batch (down to single moves). Returns moves kept."""
    if not moves:
        return 0
    lay = state.layout
    touched = np.zeros(lay.n_pieces, dtype=bool)
    touched[[t.piece_from for t in moves] + [t.piece_to for t in moves]] = True
    region = state.neighbours(touched)[lay.piece]
    sub = state.extract(region)
    # the moves' vertex numbers are the state's: map them into the sub-state
    kept = sub._kept
    new_of_old = np.full(len(state.origin), -1, dtype=np.int64)
    new_of_old[kept] = np.arange(len(kept))
    fmap = np.cumsum(region) - 1
    local = [Tooth(b=int(new_of_old[t.b]), piece_from=-1, piece_to=-1, faces=tuple(int(fmap[f]) for f in t.faces),
                   link=t.link, weld=tuple((int(new_of_old[x]), int(new_of_old[y])) for x, y in t.weld),
                   gain=t.gain, flip=None if t.flip is None else
                   (int(fmap[t.flip[0]]), int(fmap[t.flip[1]]), tuple(int(new_of_old[v]) for v in t.flip[2]),
                    tuple(int(new_of_old[v]) for v in t.flip[3]))) for t in moves]
    pieces_before = sub.layout.n_pieces
    apply_moves(sub, local)
    try:
        sub.solve()
        # a move hands faces over and never joins or splits pieces; a batch that did is refused
        ok = sub.layout.n_pieces == pieces_before and _pieces_ok(sub, stretch_limit, tol)
    except ValueError:          # a piece stopped being a disk (should not happen)
        ok = False
    if ok:
        state.splice(sub)
        return len(moves)
    state.solved_faces += sub.solved_faces
    if len(moves) == 1:
        return 0
    h = len(moves) // 2
    k = _try_batch(state, moves[:h], stretch_limit, tol)
    if k:            # the state changed: the second half is re-listed by the next round
        return k
    return _try_batch(state, moves[h:], stretch_limit, tol)


def fair_outlines(state: CutState, stretch_limit: float | None, overlap_tolerance: float, cone_tolerance: float,
                  max_fold_deg: float, max_fan: int = 2, min_faces: int = 1, rounds: int = 20,
                  flip_max_deg: float = 0.0, min_angle_deg: float = 10.0) -> int:
    """Move teeth (:func:`tooth_moves`) while that lowers the outline turn and the pieces they touch stay
    overlap-free within ``stretch_limit``; at most ``rounds`` rounds. Returns the number of moves kept."""
    total = 0
    failed: set = set()
    for _ in range(rounds):
        lay = state.layout
        moves = [t for t in tooth_moves(state, lay, cone_tolerance, max_fold_deg, max_fan, min_faces,
                                        flip_max_deg=flip_max_deg, min_angle_deg=min_angle_deg)
                 if (int(state.src[t.b]), t.link) not in failed]
        if not moves:
            break
        k = _try_batch(state, moves, stretch_limit, overlap_tolerance)
        if k == 0:
            failed.update((int(state.src[t.b]), t.link) for t in moves)
        total += k
    return total


# ---------------------------------------------------------------------------------------------------
# relaxation of seam vertices along the surface

def _star_faces(Fw, nw):
    """Per welded vertex, its faces: ``(order, start)`` with the faces of vertex w at
    ``order[start[w]:start[w+1]] // 3`` (flat corner indices sorted by vertex)."""
    flat = Fw.ravel()
    order = np.argsort(flat, kind="stable")
    start = np.searchsorted(flat[order], np.arange(nw + 1))
    return order, start


def _relaxed_position(Vw, Fw, faces, w, target, lam, N):
    """Move welded vertex ``w`` a fraction ``lam`` of the way to ``target`` (3-D) within its star, on
    the star's surface: the star is projected onto its mean plane, the moved point located in a
    projected star face and lifted back with that face's barycentric coordinates (so it lies on the
    old surface). Returns the new position, or None when the point leaves the projected star."""
    n = N[faces].sum(axis=0)
    n /= np.linalg.norm(n)
    e1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    o = Vw[w]
    proj = lambda X: np.stack([(X - o) @ e1, (X - o) @ e2], axis=-1)
    q = lam * proj(target)
    T = proj(Vw[Fw[faces]])                         # (k, 3, 2)
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    l1 = ((b[:, 0] - q[0]) * (c[:, 1] - q[1]) - (b[:, 1] - q[1]) * (c[:, 0] - q[0])) / d
    l2 = ((c[:, 0] - q[0]) * (a[:, 1] - q[1]) - (c[:, 1] - q[1]) * (a[:, 0] - q[0])) / d
    l3 = 1.0 - l1 - l2
    inside = np.flatnonzero((l1 >= -1e-12) & (l2 >= -1e-12) & (l3 >= -1e-12) & (d > 0))
    if len(inside) == 0:
        return None
    k = int(inside[0])
    return l1[k] * Vw[Fw[faces[k], 0]] + l2[k] * Vw[Fw[faces[k], 1]] + l3[k] * Vw[Fw[faces[k], 2]]


def _star_deviation(Vw, Fw, faces, w, p):
    """Largest distance from the moved star (vertex ``w`` at ``p``) to the old star: sampled at the new
    faces' centroids and the midpoints of their edges through ``w``, each against every old face."""
    tri = Fw[faces]
    Vn = Vw.copy()
    Vn[w] = p
    S = np.concatenate([Vn[tri].mean(axis=1), 0.5 * (p + Vw[tri[tri != w]])])
    k = len(faces)
    A, B, C = (np.repeat(Vw[tri[:, i]][None], len(S), axis=0).reshape(-1, 3) for i in range(3))
    Q = closest_points_on_triangles(np.repeat(S, k, axis=0), A, B, C)
    d = np.linalg.norm(Q - np.repeat(S, k, axis=0), axis=1).reshape(len(S), k).min(axis=1)
    return float(d.max())


def relax_moves(state: CutState, lay, max_fold_deg: float, flat_tolerance: float, max_deviation: float,
                min_angle_deg: float = 10.0, lam: float = 0.5, parity: int = 0) -> dict:
    """New positions ``{welded vertex: (3,)}`` for seam vertices with two copies (between two pieces or
    on the two sides of a slit) whose star faces
    differ in direction by at most ``max_fold_deg``: each moves a fraction ``lam`` towards the midpoint
    of its two seam neighbours, on the old surface (:func:`_relaxed_position`), when its new star keeps
    every angle ≥ ``min_angle_deg`` (or its old smallest angle, if less), faces the same way, stays
    within ``max_deviation`` of the old star (:func:`_star_deviation`) and no vertex inside a piece ends
    with ``|K|`` above ``max(|K| before, flat_tolerance)`` (no new cone). Only every other vertex along
    a seam (``parity``) moves in one call, and none whose star shares a face with one moved before.
    Loops in Python over the candidate vertices (hundreds): each needs its own star located and
    checked, which has no vectorised form."""
    V, F, src = state.V, state.F, state.src
    be, prt, bp = lay.bedges, lay.partner, lay.bpiece
    nb = len(be)
    P = lay.n_pieces
    if nb == 0:
        return {}
    nxt = np.arange(nb) + 1
    prv = np.arange(nb) - 1
    nxt[lay.offsets[1:P + 1] - 1] = lay.offsets[:P]
    prv[lay.offsets[:P]] = lay.offsets[1:P + 1] - 1
    nw = int(src.max()) + 1
    Vw = np.zeros((nw, 3))
    Vw[src] = V
    Fw = src[F]
    ang = corner_angles(Vw, Fw)
    wsum = np.bincount(Fw.ravel(), weights=ang.ravel(), minlength=nw)
    copies = np.bincount(src, minlength=nw)
    on_mesh_bd = np.zeros(nw, dtype=bool)
    on_mesh_bd[src[be[prt < 0].ravel()]] = True
    on_cut = np.zeros(nw, dtype=bool)
    on_cut[src[be.ravel()]] = True
    K = np.where(on_cut, 0.0, 2 * np.pi - wsum)       # the defect that matters: of vertices inside a piece
    N = face_normals(Vw, Fw)
    copy_sum = np.bincount(F.ravel(), weights=ang.ravel(), minlength=len(V))
    copy_sum[~np.isin(np.arange(len(V)), be)] = 0.0        # interior copies: their K is checked instead
    order, start = _star_faces(Fw, nw)
    cos_fold = np.cos(np.deg2rad(max_fold_deg))
    q_in, q_out = prt[prv], prt
    pb = np.where(q_out >= 0, bp[np.maximum(q_out, 0)], -1)
    # each welded vertex once: from the piece of lower id, or on a slit (both copies in one piece) from
    # its copy of lower row (the other copy's row starts where its partner row ends: nxt of q_out)
    ok = (q_in >= 0) & (q_out >= 0) & ((bp < pb) | ((bp == pb) & (np.arange(nb) < nxt[np.maximum(q_out, 0)])))
    ok &= pb == bp[np.maximum(q_in, 0)]
    sb = src[be[:, 0]]
    ok &= (copies[sb] == 2) & ~on_mesh_bd[sb]
    ok &= ((np.arange(nb) - lay.offsets[bp]) % 2) == parity
    out = {}
    busy = np.zeros(len(F), dtype=bool)               # faces of a star already moved in this call
    for r in np.flatnonzero(ok).tolist():
        w = int(sb[r])
        faces = order[start[w]:start[w + 1]] // 3
        if busy[faces].any():
            continue
        # every pair of star faces sharing an edge through w folds by at most max_fold_deg
        Ns = N[faces]
        if (Ns @ Ns.T).min() < cos_fold:
            continue
        u, x = int(src[be[prv[r], 0]]), int(src[be[r, 1]])
        target = 0.5 * (Vw[u] + Vw[x])
        p = _relaxed_position(Vw, Fw, faces, w, target, lam, N)
        if p is None:
            continue
        Vn = Vw.copy()
        Vn[w] = p
        tri = Fw[faces]
        new_ang = corner_angles(Vn, tri)
        old_ang = ang[faces]
        if new_ang.min() < min(np.deg2rad(min_angle_deg), old_ang.min()):
            continue
        if (np.einsum("ij,ij->i", face_normals(Vn, tri), Ns) < np.cos(np.deg2rad(30.0))).any():
            continue
        ring = np.unique(tri[tri != w])
        dsum = np.bincount(np.searchsorted(ring, tri[tri != w]), weights=(new_ang - old_ang)[tri != w],
                           minlength=len(ring))
        Knew = np.where(on_cut[ring], 0.0, K[ring] - dsum)
        if (np.abs(Knew) > np.maximum(np.abs(K[ring]), flat_tolerance)).any():
            continue
        # no copy on the cut may open beyond a full turn (BFF would clamp it: the outline touches itself)
        cp = F[faces]
        cps, inv = np.unique(cp, return_inverse=True)
        new_copy = copy_sum[cps] + np.bincount(inv.ravel(), weights=(new_ang - old_ang).ravel(), minlength=len(cps))
        if (new_copy > np.maximum(copy_sum[cps], FULL_TURN)).any():
            continue
        if _star_deviation(Vw, Fw, faces, w, p) > max_deviation:
            continue
        out[w] = p
        busy[faces] = True
    return out


def fair_positions(state: CutState, stretch_limit: float | None, overlap_tolerance: float, max_fold_deg: float,
                   flat_tolerance: float, max_deviation: float, sweeps: int = 6) -> int:
    """Relax seam vertices along the surface (:func:`relax_moves`), alternating the parity along the
    seams, for ``sweeps`` sweeps; a sweep is kept when the pieces it touched re-flatten overlap-free
    within ``stretch_limit``, else undone. Returns the number of vertex moves kept."""
    total = 0
    state.V3_in = np.array(state.V3_in, dtype=np.float64)      # writable (the input may be a frozen artifact's)
    for s in range(sweeps):
        lay = state.layout
        moves = relax_moves(state, lay, max_fold_deg, flat_tolerance, max_deviation, parity=s % 2)
        if not moves:
            continue
        w = np.fromiter(moves.keys(), dtype=np.int64)
        P = np.stack([moves[int(k)] for k in w])
        rows = np.flatnonzero(np.isin(state.src_in, w))
        saved = state.V3_in[rows].copy(), state.dirty.copy(), state.checked.copy()
        pos = np.searchsorted(np.sort(w), state.src_in[rows])
        state.V3_in[rows] = P[np.argsort(w)][pos]
        moved = np.isin(state.src, w)
        state._touch(moved)
        touched = np.zeros(lay.n_pieces, dtype=bool)
        touched[lay.piece[moved[state.F].any(axis=1)]] = True
        region = state.neighbours(touched)[lay.piece]
        sub = state.extract(region)
        sub.solve()
        if _pieces_ok(sub, stretch_limit, overlap_tolerance):
            state.splice(sub)
            total += len(moves)
        else:
            state.solved_faces += sub.solved_faces
            state.V3_in[rows], state.dirty, state.checked = saved
            state._version += 1
    return total
