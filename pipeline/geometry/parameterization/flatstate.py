"""The evolving cut mesh of the flatten stage and its flattening, re-solved only where it changed.

:class:`CutState` holds the cut mesh (faces over vertices that each descend from one input cut
vertex), its plane positions ``uv`` and the BFF quantities per vertex. Topology edits (:meth:`split`
along edges, :meth:`weld` of vertex pairs) keep the faces in order, carry ``uv`` over to the new
vertex numbering and mark the faces they touch dirty. :meth:`solve` re-flattens the dirty pieces
only (a piece is dirty when one of its faces is):

* the sub-mesh of the dirty pieces is flattened by BFF (:func:`pipeline.geometry.parameterization.bff.bff_flatten`),
  the two copies of a glued edge inside it sharing one length as usual;
* a glued edge whose partner lies in a clean piece keeps that partner's current plane length
  (``fixed_lengths``: the closure projection ``s = s* − W⁻¹Cᵀ(C W⁻¹Cᵀ)⁻¹C s*`` moves only the free
  lengths), so glued pairs still match exactly while the clean pieces keep their ``uv`` bit for bit;
* a dirty piece left with less than ``min_free_fraction`` of its perimeter free, or whose curve does
  not close with its fixed lengths, takes its clean neighbours into the solve (repeated; in the end
  everything is solved jointly, the plain BFF).
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.parameterization.bff import bff_flatten
from pipeline.geometry.parameterization.lscm import lscm_flatten
from pipeline.geometry.parameterization.overlap import face_stretch
from pipeline.geometry.parameterization.pieces import PieceLayout, compact, piece_layout, split_vertices, weld_pairs

__all__ = ["CutState"]


class CutState:
    """The cut mesh being edited by the flatten stage, with its per-piece flattening.

    ``method`` ``"bff"`` or ``"lscm"``; ``max_angle_deg`` the largest plane angle a boundary vertex may
    get (None: pure BFF), ``stuck_angle_deg`` the stricter one for vertices marked ``strict``.
    Per vertex: ``uv`` (n,2), ``k_raw``/``k_target`` the BFF target curvature before/after clamping,
    ``clamped`` (bool). Per face: ``dirty`` (re-solve its piece), ``checked`` (its piece was found
    overlap-free since it was last solved). ``solved_faces`` counts the faces flattened so far.
    ``seam_keys``: the glued edges of the cut mesh the state was first made from (as developed-mesh
    vertex pairs, :meth:`seam_edge_mask`; a sub-state gets its parent's), None: the glued edges of ``F``.
    """

    def __init__(self, V3, F, src, seam=None, method: str = "bff", max_angle_deg: float | None = 360.0,
                 stuck_angle_deg: float = 350.0, min_free_fraction: float = 0.25, seam_keys=None):
        self.V3_in, self.src_in = np.asarray(V3, dtype=np.float64), np.asarray(src, dtype=np.int64)
        self.F = np.asarray(F, dtype=np.int64)
        n, m = len(self.V3_in), len(self.F)
        self.origin = np.arange(n, dtype=np.int64)
        self.strict_in = np.zeros(n, dtype=bool)       # per input vertex: stricter boundary angle limit
        self.seam_in = np.zeros(n, dtype=bool) if seam is None else np.asarray(seam).astype(bool)
        self.method, self.max_angle_deg, self.stuck_angle_deg = method, max_angle_deg, stuck_angle_deg
        self.min_free_fraction = min_free_fraction
        self.uv = np.zeros((n, 2))
        self.k_raw = np.zeros(n)
        self.k_target = np.zeros(n)
        self.clamped = np.zeros(n, dtype=bool)
        self.unclamped = np.ones(n, dtype=bool)        # last solved without the boundary angle limit
        self.dirty = np.ones(m, dtype=bool)
        self.checked = np.zeros(m, dtype=bool)
        self.touched = np.zeros(m, dtype=bool)         # faces re-solved since the last reset
        self.stretch = np.ones(m)                      # max(σ1, 1/σ2) of each face as last solved
        self.welded = np.zeros(m, dtype=bool)          # faces of pieces welded to a neighbour when stuck
        self.solved_faces = 0
        self.layout: PieceLayout | None = None
        self.outer_keys = np.zeros(0, dtype=np.int64)  # (src a, src b) of edges glued outside (sub-states)
        self.outer_len = np.zeros(0)
        self.key_base = int(self.src_in.max()) + 1 if n else 1
        # keys of the (src a, src b) pairs of the input cut mesh's glued edges (:meth:`seam_edge_mask`)
        self.seam_keys = self._glued_keys() if seam_keys is None else seam_keys
        self._faces = self._kept = None                # where a sub-state came from
        self._version, self._pending = 0, None         # edits bump the version; pending() caches by it

    # ------------------------------------------------------------------ views

    def _glued_keys(self) -> np.ndarray:
        """Sorted keys ``min·key_base + max`` of the developed-mesh vertex pairs of the boundary edges
        of ``F`` that have a copy (the glued edges, the cut's seams), from the faces as they are now."""
        if not len(self.F):
            return np.zeros(0, dtype=np.int64)
        E, fe = unique_edges(self.F)
        B = self.src_in[E[np.bincount(fe.ravel(), minlength=len(E)) == 1]]
        keys, count = np.unique(B.min(axis=1) * self.key_base + B.max(axis=1), return_counts=True)
        return keys[count > 1]

    def seam_edge_mask(self, E) -> np.ndarray:
        """(k,) bool: whether each vertex pair ``E`` (k,2) copies a glued edge of the cut mesh the
        state was made from (a seam of the cut stage, also after it was welded inside a piece)."""
        s = self.src[np.asarray(E, dtype=np.int64).reshape(-1, 2)]
        key = s.min(axis=1) * self.key_base + s.max(axis=1)
        i = np.minimum(np.searchsorted(self.seam_keys, key), max(len(self.seam_keys) - 1, 0))
        return (self.seam_keys[i] == key) if len(self.seam_keys) else np.zeros(len(key), dtype=bool)

    @property
    def V(self):
        return self.V3_in[self.origin]

    @property
    def src(self):
        return self.src_in[self.origin]

    @property
    def seam(self):
        return self.seam_in[self.origin]

    def _remap(self, old_of_new):
        for name in ("uv", "k_raw", "k_target", "clamped", "unclamped"):
            setattr(self, name, getattr(self, name)[old_of_new])
        self.origin = self.origin[old_of_new]

    def _touch(self, verts_old_mask):
        """Mark dirty (and unchecked) every face with a vertex in the mask (old numbering)."""
        hit = verts_old_mask[self.F].any(axis=1)
        self._version += 1
        self.dirty |= hit
        self.checked &= ~hit

    # ------------------------------------------------------------------ sub-states

    def extract(self, face_mask) -> "CutState":
        """The sub-state of the (whole) pieces with faces in ``face_mask``, current layout required.

        It carries the flattening over; its boundary edges glued to pieces outside keep their partners'
        plane lengths (``outer_keys``/``outer_len``) whenever it re-solves, so after :meth:`splice`
        every glued pair still matches and the pieces outside are untouched."""
        lay = self.layout
        fsel = np.asarray(face_mask, dtype=bool)
        Fs, kept = compact(self.F[fsel], len(self.origin))
        sub = CutState(self.V[kept], Fs, self.src[kept], self.seam[kept], method=self.method,
                       max_angle_deg=self.max_angle_deg, stuck_angle_deg=self.stuck_angle_deg,
                       min_free_fraction=self.min_free_fraction, seam_keys=self.seam_keys)
        sub.strict_in = self.strict_in[self.origin[kept]]
        for name in ("uv", "k_raw", "k_target", "clamped", "unclamped"):
            setattr(sub, name, getattr(self, name)[kept].copy())
        sub.dirty, sub.checked, sub.stretch = self.dirty[fsel].copy(), self.checked[fsel].copy(), self.stretch[fsel]
        sub.welded = self.welded[fsel]
        inside = np.zeros(lay.n_pieces, dtype=bool)
        inside[lay.piece[fsel]] = True
        e, prt = lay.bedges, lay.partner
        rows = np.flatnonzero(inside[lay.bpiece] & (prt >= 0))
        rows = rows[~inside[lay.bpiece[prt[rows]]]]
        src = self.src
        keys = src[e[rows, 0]] * self.key_base + src[e[rows, 1]]
        q = prt[rows]
        lens = np.linalg.norm(self.uv[e[q, 1]] - self.uv[e[q, 0]], axis=1)
        order = np.argsort(keys)
        sub.outer_keys, sub.outer_len, sub.key_base = keys[order], lens[order], self.key_base
        sub.layout = piece_layout(Fs, len(kept), src[kept])
        sub._faces, sub._kept = fsel, kept
        return sub

    def splice(self, sub: "CutState") -> PieceLayout:
        """Put an edited and solved sub-state (from :meth:`extract`) back in place; returns the layout."""
        fsel, kept = sub._faces, sub._kept
        n = len(self.origin)
        stay = np.ones(n, dtype=bool)
        stay[kept] = False
        old = np.flatnonzero(stay)
        remap = np.full(n, -1, dtype=np.int64)
        remap[old] = np.arange(len(old))
        F = remap[self.F]
        F[fsel] = sub.F + len(old)
        self.F = F
        self.strict_in[self.origin[kept]] = sub.strict_in      # marked or relaxed in the sub-state
        self.origin = np.concatenate([self.origin[old], self.origin[kept[sub.origin]]])
        for name in ("uv", "k_raw", "k_target", "clamped", "unclamped"):
            setattr(self, name, np.concatenate([getattr(self, name)[old], getattr(sub, name)]))
        for name in ("dirty", "checked", "touched", "stretch", "welded"):
            getattr(self, name)[fsel] = getattr(sub, name)
        self.solved_faces += sub.solved_faces
        self._version += 1
        self.layout = piece_layout(self.F, len(self.origin), self.src)
        return self.layout

    # ------------------------------------------------------------------ topology edits

    def weld(self, pairs):
        """Weld vertex pairs (k,2); the faces around them become dirty."""
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        mask = np.zeros(len(self.origin), dtype=bool)
        mask[pairs.ravel()] = True
        self._touch(mask)
        self.F, kept = weld_pairs(self.F, len(self.origin), pairs)
        self._remap(kept)

    def split(self, edge_mask, E, fe):
        """Duplicate vertices along the unique edges ``E[edge_mask]``; the faces around them become dirty."""
        F_new, parent = split_vertices(self.F, edge_mask, E, fe)
        dup = np.bincount(parent, minlength=len(self.origin)) > 1
        self._touch(dup)
        self.F = F_new
        self._remap(parent)

    def mark_strict(self, faces):
        """Stricter boundary angles for the vertices of these faces; their pieces become dirty."""
        v = np.unique(self.F[faces])
        self.strict_in[self.origin[v]] = True
        mask = np.zeros(len(self.origin), dtype=bool)
        mask[v] = True
        self._touch(mask)

    def relax_strict(self, faces):
        """Undo :meth:`mark_strict` for the vertices of these faces (back to ``max_angle_deg``); their
        pieces become dirty."""
        v = np.unique(self.F[faces])
        self.strict_in[self.origin[v]] = False
        mask = np.zeros(len(self.origin), dtype=bool)
        mask[v] = True
        self._touch(mask)

    # ------------------------------------------------------------------ flattening

    def lower_turning(self) -> np.ndarray | None:
        """Per-vertex lower bound on the target turning k̃ (π − largest plane angle), or None."""
        if self.max_angle_deg is None:
            return None
        lo = np.full(len(self.origin), np.pi - np.deg2rad(self.max_angle_deg))
        lo[self.strict_in[self.origin]] = np.pi - np.deg2rad(self.stuck_angle_deg)
        return lo

    def pending(self, clamp: bool = True) -> np.ndarray:
        """Refresh ``layout`` and return the pieces the next :meth:`solve` re-flattens (bool per piece):
        those with a dirty face, and with ``clamp`` those solved without the boundary angle limit that
        break it."""
        if self._pending is not None and self._pending[:2] == (self._version, clamp):
            return self._pending[2].copy()
        lay = self.layout = piece_layout(self.F, len(self.origin), self.src)
        dirty_p = np.zeros(lay.n_pieces, dtype=bool)
        dirty_p[lay.piece[self.dirty]] = True
        lo = self.lower_turning() if clamp and self.method == "bff" else None
        if lo is not None:
            a = lay.bedges[:, 0]
            dirty_p[lay.bpiece[self.unclamped[a] & (self.k_raw[a] < lo[a] - 1e-12)]] = True
        self._pending = (self._version, clamp, dirty_p.copy())
        return dirty_p

    def neighbours(self, piece_mask) -> np.ndarray:
        """The pieces in piece_mask and those sharing a glued edge with them (current layout)."""
        return self._grow(self.layout, piece_mask, piece_mask)

    def solve(self, clamp: bool = True) -> PieceLayout:
        """Re-flatten the dirty pieces (all of them the first time); returns the current layout."""
        dirty_p = self.pending(clamp)
        lay = self.layout
        lo = self.lower_turning() if clamp and self.method == "bff" else None
        if dirty_p.any():
            self._solve_pieces(lay, dirty_p, lo)
            self._version += 1
        self.dirty[:] = False
        self.layout = lay
        return lay

    def _free_enough(self, lay, dirty_p) -> np.ndarray:
        """Per piece: True unless it is dirty and less than min_free_fraction of its perimeter is free."""
        e, prt = lay.bedges, lay.partner
        l = np.linalg.norm(self.V[e[:, 1]] - self.V[e[:, 0]], axis=1)
        fixed = ((prt >= 0) & ~dirty_p[lay.bpiece[np.maximum(prt, 0)]]) | self._outer_fixed(lay)
        P = lay.n_pieces
        tot = np.bincount(lay.bpiece, weights=l, minlength=P)
        free = np.bincount(lay.bpiece, weights=l * ~fixed, minlength=P)
        return ~dirty_p | (free >= self.min_free_fraction * tot)

    def _grow(self, lay, dirty_p, bad_p) -> np.ndarray:
        """Add the clean neighbours (across glued edges) of the pieces in bad_p to the dirty set."""
        rows = np.flatnonzero(bad_p[lay.bpiece] & (lay.partner >= 0))
        grown = dirty_p.copy()
        grown[lay.bpiece[lay.partner[rows]]] = True
        return grown

    def _solve_pieces(self, lay, dirty_p, lo):
        """Solve the dirty pieces, first taking in the neighbours of those with too little free
        perimeter, then of those whose curve did not close (residual > 1e-9 of the perimeter) with
        their fixed lengths, re-solving until none is left or nothing more can be taken in."""
        for _ in range(lay.n_pieces + 1):
            ok = self._free_enough(lay, dirty_p)
            if ok.all():
                break
            grown = self._grow(lay, dirty_p, ~ok)
            if np.array_equal(grown, dirty_p):
                break
            dirty_p = grown
        for _ in range(lay.n_pieces + 1):
            closure = self._solve_subset(lay, dirty_p, lo)
            bad = np.zeros(lay.n_pieces, dtype=bool)
            bad[closure[0][closure[1] > 1e-9]] = True
            grown = self._grow(lay, dirty_p, bad)
            if not bad.any() or np.array_equal(grown, dirty_p):
                return
            dirty_p = grown

    def _solve_subset(self, lay, dirty_p, lo):
        """Flatten the pieces in dirty_p with glued edges to clean pieces at their partners' lengths.
        Returns (global piece ids, closure residual of each) of the pieces solved."""
        n = len(self.origin)
        fsel = dirty_p[lay.piece]
        Fs, kept = compact(self.F[fsel], n)
        V, src = self.V[kept], self.src[kept]
        whole = bool(fsel.all()) and len(kept) == n      # then compact() kept the numbering
        sub = lay if whole else piece_layout(Fs, len(kept), src)
        if self.method == "lscm":
            uv, info = lscm_flatten(V, Fs, src, layout=sub)
            info["closure_pieces"] = np.zeros(sub.n_pieces)
        else:
            fixed = self._fixed_lengths(lay, dirty_p, sub, kept)
            uv, info = bff_flatten(V, Fs, src, layout=sub, min_turning=None if lo is None else lo[kept],
                                   fixed_lengths=fixed)
            self.k_raw[kept] = info["k_target_raw"]
            self.k_target[kept] = info["k_target"]
            clamped = np.zeros(len(kept), dtype=bool)
            if lo is not None:
                clamped[sub.bedges[:, 0]] = info["k_target_raw"][sub.bedges[:, 0]] < lo[kept][sub.bedges[:, 0]] - 1e-12
            self.clamped[kept] = clamped
            self.unclamped[kept] = lo is None
        self.uv[kept] = uv
        self.stretch[fsel] = face_stretch(V, Fs, uv)
        self.solved_faces += len(Fs)
        self.checked[fsel] = False
        self.touched |= fsel
        return self._global_piece(lay, fsel, sub), np.asarray(info["closure_pieces"])

    @staticmethod
    def _global_piece(lay, fsel, sub) -> np.ndarray:
        """Global piece id of each piece of the sub-mesh (sub pieces are unions of faces in order)."""
        faces = np.flatnonzero(fsel)
        first = np.full(sub.n_pieces, len(faces), dtype=np.int64)
        np.minimum.at(first, sub.piece, np.arange(len(faces)))
        return lay.piece[faces[first]]

    def _fixed_lengths(self, lay, dirty_p, sub, kept) -> np.ndarray:
        """(nb_sub,) plane length of the partner copy for glued edges whose partner is clean, else NaN."""
        n = len(self.origin)
        e = lay.bedges
        gkey = e[:, 0] * n + e[:, 1]
        order = np.argsort(gkey)
        se = kept[sub.bedges]
        rows = order[np.searchsorted(gkey[order], se[:, 0] * n + se[:, 1])]
        prt = lay.partner[rows]
        out = np.full(len(rows), np.nan)
        clean = (prt >= 0) & ~dirty_p[lay.bpiece[np.maximum(prt, 0)]]
        q = prt[clean]
        out[clean] = np.linalg.norm(self.uv[e[q, 1]] - self.uv[e[q, 0]], axis=1)
        if len(self.outer_keys):
            src = self.src
            lone = np.flatnonzero(prt < 0)
            k = src[e[rows[lone], 0]] * self.key_base + src[e[rows[lone], 1]]
            pos = np.minimum(np.searchsorted(self.outer_keys, k), len(self.outer_keys) - 1)
            hit = self.outer_keys[pos] == k
            out[lone[hit]] = self.outer_len[pos[hit]]
        return out

    def _outer_fixed(self, lay) -> np.ndarray:
        """(nb,) True for boundary rows glued to a piece outside this sub-state."""
        if len(self.outer_keys) == 0:
            return np.zeros(len(lay.bedges), dtype=bool)
        src = self.src
        k = src[lay.bedges[:, 0]] * self.key_base + src[lay.bedges[:, 1]]
        pos = np.minimum(np.searchsorted(self.outer_keys, k), len(self.outer_keys) - 1)
        return (self.outer_keys[pos] == k) & (lay.partner < 0)
