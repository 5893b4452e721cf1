"""Ruling lines and planar-quad strips of a (piecewise) discrete developable mesh (thesis §7.1).

Definition 7.2: a vertex is *flat* when its star is planar, a *hinge* when its star splits into two
edge-connected planar regions, otherwise a *seam* vertex.  Removing the edges with zero dihedral
angle from a discrete developable mesh leaves a collection of planar-quad (PQ) strips whose bent
edges are antiparallel pairs at every hinge vertex (Lemma 7.1) and chain into ruling lines from
boundary to boundary (Lemma 7.2).  Here "zero" means ``|dihedral| <= dihedral_tol``.

Pipeline of pure functions (all indices refer to ``unique_edges(F)`` / the vertex and face arrays):

* :func:`classify_edges` — bent (non-flat) edges;
* :func:`classify_vertices` — FLAT / HINGE / END (boundary vertex with one bent edge) / SEAM;
* :func:`trace_chains` — maximal chains of bent edges through hinge vertices;
* :func:`flat_regions` — faces connected across flat edges (each one planar within tolerance);
* :func:`extract_strips` — everything together: rulings, strips (flat regions bounded by exactly two
  rulings), patches (maximal sequences of strips sharing rulings, ordered and consistently oriented),
  planar polygons (other flat regions) and the quality measures.

Classification rules that go beyond the thesis (documented choices):

* A single bent edge with a seam vertex at either end is a *seam edge*, not a ruling (curved seams
  are chains of such edges, and a seam reaching the mesh boundary ends in such an edge).  A ruling
  therefore has an interior hinge vertex, or is one edge from boundary to boundary.  (On very coarse
  meshes a genuine one-edge ruling ending on a seam is therefore lost: it is counted as seam.)
* A chain is a ruling only if its two sides lie in two different flat regions.
* Closed chains (all vertices hinge, e.g. a straight fold around a tube) are reported, not used.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.geometry.core.topology import boundary_vertex_mask, edge_faces, graph_components, unique_edges
from pipeline.geometry.core.quantities import dihedral_angles, face_areas

FLAT, HINGE, END, SEAM = 0, 1, 2, 3
VERTEX_CLASS_NAMES = ("flat", "hinge", "end", "seam")


def default_dihedral_tol(V, F) -> float:
    """Scale-derived flat-edge tolerance in radians: a quarter of the bend ``h/R`` per edge of a curve of
    radius ``R`` (half the bounding-box diagonal) sampled at the mean edge length ``h``; clipped to
    [0.05°, 5°]."""
    V = np.asarray(V, float)
    E, _ = unique_edges(F)
    h = float(np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1).mean())
    R = 0.5 * float(np.linalg.norm(V.max(axis=0) - V.min(axis=0))) or 1.0
    return float(np.clip(0.25 * h / R, np.radians(0.05), np.radians(5.0)))


def classify_edges(V, F, dihedral_tol: float, edges=None):
    """``(E, faces, dihedral, bent)``: unique edges, their two faces, signed dihedral angles and the mask
    ``|dihedral| > dihedral_tol`` (boundary edges are never bent)."""
    E, fe = unique_edges(F) if edges is None else edges
    ef = edge_faces(F, (E, fe))
    phi = dihedral_angles(V, F, edges=(E, fe), edge_faces=ef)
    bent = (np.abs(phi) > dihedral_tol) & (ef[:, 0] >= 0) & (ef[:, 1] >= 0)
    return E, ef, phi, bent


def _incident(E: np.ndarray, mask: np.ndarray, n: int):
    """CSR of the masked edges around each vertex: ``(ptr, edge ids)``."""
    ids = np.flatnonzero(mask)
    ends = np.concatenate([E[ids, 0], E[ids, 1]])
    eids = np.concatenate([ids, ids])
    order = np.argsort(ends, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, ends + 1, 1)
    return np.cumsum(ptr), eids[order]


def classify_vertices(V, F, E, bent, straight_tol: float):
    """Vertex classes (Definition 7.2, Lemma 7.1) from the bent edges.

    Interior vertex: FLAT with no bent edge; HINGE with exactly two bent edges whose directions
    (pointing away from the vertex) make an angle ``>= π − straight_tol`` (an antiparallel pair);
    SEAM otherwise.  Boundary vertex: FLAT with none, END with one, SEAM with more.
    Returns ``(cls (n,) int8, ptr, inc)`` with the bent-edge incidence in CSR form.
    """
    V = np.asarray(V, float)
    n = len(V)
    ptr, inc = _incident(E, bent, n)
    deg = np.diff(ptr)
    bnd = boundary_vertex_mask(F, n)
    cls = np.full(n, SEAM, dtype=np.int8)
    cls[deg == 0] = FLAT
    cls[bnd & (deg == 1)] = END
    two = np.flatnonzero(~bnd & (deg == 2))
    if len(two):
        e0, e1 = inc[ptr[two]], inc[ptr[two] + 1]

        def away(e, v):
            other = np.where(E[e, 0] == v, E[e, 1], E[e, 0])
            d = V[other] - V[v]
            return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)

        c = np.einsum("ij,ij->i", away(e0, two), away(e1, two))
        cls[two[c <= -np.cos(straight_tol)]] = HINGE
    return cls, ptr, inc


def trace_chains(E, bent, cls, ptr, inc):
    """Maximal chains of bent edges whose interior vertices are hinge vertices (Lemma 7.2).

    Returns a list of ``(vertices, edges, closed)``: ``vertices`` ordered along the chain (for a closed
    chain the first vertex is not repeated), ``edges`` the bent edge ids in order.  A Python walk over
    the bent edges (each visited once).
    """
    E_l = E.tolist()
    ptr_l, inc_l, cls_l = ptr.tolist(), inc.tolist(), cls.tolist()
    seen = np.zeros(len(E), dtype=bool)
    chains = []

    def step(v, e):
        """From hinge vertex v arrived through edge e: the other bent edge, or -1."""
        a, b = inc_l[ptr_l[v]], inc_l[ptr_l[v] + 1]
        return b if a == e else a

    for e0 in np.flatnonzero(bent).tolist():
        if seen[e0]:
            continue
        seen[e0] = True
        a, b = E_l[e0]
        # walk forward from b
        fwd_v, fwd_e = [b], []
        v, e, closed = b, e0, False
        while cls_l[v] == HINGE:
            e = step(v, e)
            if e == e0:
                closed = True
                break
            seen[e] = True
            fwd_e.append(e)
            p, q = E_l[e]
            v = q if p == v else p
            fwd_v.append(v)
        if closed:
            verts = [a] + fwd_v[:-1]
            chains.append((np.asarray(verts), np.asarray([e0] + fwd_e), True))
            continue
        back_v, back_e = [], []
        v, e = a, e0
        while cls_l[v] == HINGE:
            e = step(v, e)
            seen[e] = True
            back_e.append(e)
            p, q = E_l[e]
            v = q if p == v else p
            back_v.append(v)
        verts = back_v[::-1] + [a] + fwd_v
        edges = back_e[::-1] + [e0] + fwd_e
        chains.append((np.asarray(verts), np.asarray(edges), False))
    return chains


def flat_regions(F, E, ef, bent) -> tuple[int, np.ndarray]:
    """Faces connected across interior flat (non-bent) edges: ``(count, label per face)``."""
    m = len(F)
    keep = (~bent) & (ef[:, 0] >= 0) & (ef[:, 1] >= 0)
    return graph_components(m, ef[keep])


def region_outlines(F, region: np.ndarray, nreg: int):
    """Boundary loops of every flat region (the planar polygons), as a list per region of vertex
    arrays in the faces' orientation (region on the left).  A region's boundary half-edges are those
    whose opposite face is missing or lies in another region; they are chained by their end vertex (a
    Python walk over all boundary half-edges; at a pinch vertex one continuation is taken)."""
    F = np.asarray(F, np.int64)
    src = F[:, [1, 2, 0]].ravel()
    dst = F[:, [2, 0, 1]].ravel()
    face = np.repeat(np.arange(len(F)), 3)
    n = int(F.max()) + 1 if F.size else 1
    key = src * n + dst
    twin_key = dst * n + src
    order = np.argsort(key)
    pos = np.searchsorted(key[order], twin_key)
    pos = np.minimum(pos, len(key) - 1)
    has_twin = key[order][pos] == twin_key
    twin_face = np.where(has_twin, face[order][pos], -1)
    reg = region[face]
    on_bnd = (twin_face < 0) | (region[np.maximum(twin_face, 0)] != reg)
    b_src, b_dst, b_reg = src[on_bnd].tolist(), dst[on_bnd].tolist(), reg[on_bnd].tolist()
    nxt = {}
    for i, (a, r) in enumerate(zip(b_src, b_reg)):
        nxt.setdefault((r, a), i)
    used = [False] * len(b_src)
    out = [[] for _ in range(nreg)]
    for i in range(len(b_src)):
        if used[i]:
            continue
        loop, j = [], i
        while j is not None and not used[j]:
            used[j] = True
            loop.append(b_src[j])
            j = nxt.get((b_reg[j], b_dst[j]))
        out[b_reg[i]].append(np.asarray(loop, dtype=np.int64))
    return out


def plane_fit_error(P: np.ndarray) -> float:
    """Max distance of points ``P (k,3)`` to their least-squares plane."""
    P = np.asarray(P, float)
    if len(P) < 4:
        return 0.0
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    return float(np.abs((P - c) @ vt[-1]).max())


def line_fit_error(P: np.ndarray) -> float:
    """Max distance of points ``P (k,3)`` to the line through the first and last point."""
    P = np.asarray(P, float)
    if len(P) < 3:
        return 0.0
    d = P[-1] - P[0]
    L = np.linalg.norm(d)
    if L == 0:
        return float(np.linalg.norm(P - P[0], axis=1).max())
    return float(np.linalg.norm(np.cross(P - P[0], d / L), axis=1).max())


@dataclass
class StripData:
    """Result of :func:`extract_strips` (all plain arrays; see the field comments)."""

    dihedral_tol: float
    vertex_class: np.ndarray            # (n,) int8: FLAT/HINGE/END/SEAM
    edge_bent: np.ndarray               # (ne,) bool over unique_edges(F)
    edge_kind: np.ndarray               # (ne,) int8: 0 flat, 1 ruling, 2 seam, 3 other bent (closed / same region)
    face_region: np.ndarray             # (m,) flat-region label per face
    face_patch: np.ndarray              # (m,) patch of the strip a face belongs to, -1 if none
    region_is_strip: np.ndarray         # (nr,) bool
    rulings: list                       # list of vertex-index arrays (every ruling chain)
    ruling_regions: np.ndarray          # (k,2) regions on the two sides
    ruling_straightness: np.ndarray     # (k,) max distance of chain vertices to the end-point line
    ruling_length: np.ndarray           # (k,)
    ruling_dihedral: np.ndarray         # (k,) mean |dihedral| along each ruling (rad)
    ruling_crease: np.ndarray           # (k,) bool: sharper than crease_tol (patches split there)
    patches: list                       # list of dicts: rulings (ordered ids), reversed (bool per ruling),
    #                                     strips (region ids between consecutive rulings), closed (bool)
    strip_planarity: np.ndarray         # (s,) max distance of each strip quad's corners to their plane
    strip_region_planarity: np.ndarray  # (s,) max distance of each strip region's vertices to its plane
    closed_chains: int = 0
    stats: dict = field(default_factory=dict)


def residual_bends(V, E, phi, bent, ruling, energy, align_tol: float, energy_tol: float,
                   crease_tol: float) -> np.ndarray:
    """Mask of the bent edges that are residual non-developability rather than rulings or seams.

    On a developable surface every bend runs along a ruling r: two faces with N_f, N_g ⊥ r meet at
    an edge parallel to N_f × N_g ∥ r (thesis Lemma 7.1). On an approximately developable mesh, edges
    across the rulings keep small bends. An edge is residual when it bends less than ``crease_tol``,
    both its end vertices are developable (per-vertex energy ≤ ``energy_tol``) and it deviates from
    the ruling field ``ruling`` (n,3) by more than ``align_tol`` (radians) at both ends. Treating these
    as flat lets strips span them; their bend shows up as the strips' planarity error.
    """
    d = V[E[:, 1]] - V[E[:, 0]]
    t = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    r = ruling / np.maximum(np.linalg.norm(ruling, axis=1, keepdims=True), 1e-300)
    aligned = np.maximum(np.abs(np.einsum("ij,ij->i", t, r[E[:, 0]])), np.abs(np.einsum("ij,ij->i", t, r[E[:, 1]])))
    developable = (energy[E[:, 0]] <= energy_tol) & (energy[E[:, 1]] <= energy_tol)
    return bent & developable & (aligned < np.cos(align_tol)) & (np.abs(phi) < crease_tol)


def extract_strips(V, F, dihedral_tol: float | None = None, straight_tol: float = np.radians(10.0),
                   crease_tol: float = np.radians(20.0), residual: np.ndarray | None = None) -> StripData:
    """Rulings, PQ strips and patches of a triangle mesh (thesis §7.1; module docstring for the rules).

    ``dihedral_tol`` (radians; default :func:`default_dihedral_tol`) separates flat from bent edges;
    ``straight_tol`` (radians) is how far two bent edges at a hinge vertex may deviate from antiparallel;
    a ruling whose mean |dihedral| exceeds ``crease_tol`` is a crease (a sharp straight fold): patches
    end there (the next patch starts at the same ruling), so one smooth surface never spans a fold.
    ``residual(E, phi, bent) -> mask`` (optional, e.g. :func:`residual_bends`) names bent edges to
    treat as flat.
    """
    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    tol = default_dihedral_tol(V, F) if dihedral_tol is None else float(dihedral_tol)
    E, ef, phi, bent = classify_edges(V, F, tol)
    n_residual = 0
    if residual is not None:
        res = residual(E, phi, bent)
        n_residual = int(res.sum())
        bent = bent & ~res
    cls, ptr, inc = classify_vertices(V, F, E, bent, straight_tol)
    chains = trace_chains(E, bent, cls, ptr, inc)
    nreg, region = flat_regions(F, E, ef, bent)

    edge_kind = np.zeros(len(E), dtype=np.int8)
    rulings, rreg, rdih, ruling_first_edge, closed_chains = [], [], [], [], 0
    for verts, edges, closed in chains:
        if closed:
            closed_chains += 1
            edge_kind[edges] = 3
            continue
        if len(edges) == 1 and (cls[verts[0]] == SEAM or cls[verts[-1]] == SEAM):
            edge_kind[edges] = 2
            continue
        sides = np.unique(region[ef[edges].ravel()])
        if len(sides) != 2:
            edge_kind[edges] = 3
            continue
        edge_kind[edges] = 1
        rulings.append(verts)
        ruling_first_edge.append(int(edges[0]))
        rreg.append(sides)
        rdih.append(float(np.abs(phi[edges]).mean()))
    k = len(rulings)
    crease = np.asarray(rdih, float) > crease_tol
    rreg = np.asarray(rreg, dtype=np.int64).reshape(k, 2)

    # strips: flat regions bounded by exactly two distinct rulings
    cnt = np.bincount(rreg.ravel(), minlength=nreg)
    is_strip = cnt == 2
    region_rulings = [[] for _ in range(nreg)]
    for r, (p, q) in enumerate(rreg.tolist()):
        region_rulings[p].append(r)
        region_rulings[q].append(r)

    # patches: walk strip -> shared ruling -> strip
    used = np.zeros(nreg, dtype=bool)
    patches = []
    for s0 in np.flatnonzero(is_strip).tolist():
        if used[s0]:
            continue
        # find an end of this component (walk one way until a non-strip or back to s0)
        s, r_in = s0, region_rulings[s0][0]
        start_s, start_r, closed = s0, region_rulings[s0][0], False
        while True:
            p, q = rreg[r_in]
            nxt = q if p == s else p
            if not is_strip[nxt] or crease[r_in]:
                start_s, start_r = s, r_in
                break
            if nxt == s0:
                closed = True
                start_s, start_r = s0, region_rulings[s0][0]
                break
            a, b = region_rulings[nxt]
            r_in = b if a == r_in else a
            s = nxt
        # walk forward from start_s entering through start_r
        order, strips = [start_r], []
        s, r = start_s, start_r
        while True:
            used[s] = True
            strips.append(s)
            a, b = region_rulings[s]
            r = b if a == r else a
            order.append(r)
            p, q = rreg[r]
            nxt = q if p == s else p
            if not is_strip[nxt] or used[nxt] or crease[r]:
                break
            s = nxt
        patches.append({"rulings": order, "strips": strips,
                        "closed": bool(closed and order[-1] == order[0] and len(order) > 2)})

    # orient rulings consistently along each patch from the mesh orientation: the strip after a ruling
    # (in patch order) lies on the left of the ruling's first half-edge, the strip before it on the
    # right — so consecutive rulings run the same way across every strip (rails never cross)
    def left_region(r):
        c = rulings[r]
        e = ruling_first_edge[r]
        f = ef[e, 0] if c[0] < c[1] else ef[e, 1]
        return region[f] if f >= 0 else -1

    for pa in patches:
        rev = []
        order, strips = pa["rulings"], pa["strips"]
        for j, r in enumerate(order):
            after = strips[j] if j < len(strips) else None
            before = strips[j - 1] if j > 0 else None
            lr = left_region(r)
            if after is not None:
                flip = lr != after
            else:
                flip = lr == before
            rev.append(bool(flip))
        pa["reversed"] = rev

    face_patch = np.full(len(F), -1, dtype=np.int64)
    strip_planarity, strip_region_planarity = [], []
    for pi, pa in enumerate(patches):
        for j, s in enumerate(pa["strips"]):
            face_patch[region == s] = pi
            ends = []
            for r, flip in zip(pa["rulings"][j:j + 2], pa["reversed"][j:j + 2]):
                c = rulings[r]
                ends += [V[c[0]], V[c[-1]]]
            strip_planarity.append(plane_fit_error(np.asarray(ends)))
            strip_region_planarity.append(plane_fit_error(V[np.unique(F[region == s])]))

    straight = np.array([line_fit_error(V[c]) for c in rulings])
    length = np.array([np.linalg.norm(V[c[-1]] - V[c[0]]) for c in rulings])
    areas = face_areas(V, F)
    total = float(areas.sum()) or 1.0
    strip_faces = is_strip[region]
    stats = {
        "dihedral_tol_deg": float(np.degrees(tol)),
        "edges_bent": int(bent.sum()), "edges_residual": n_residual,
        "vertices_flat": int((cls == FLAT).sum()), "vertices_hinge": int((cls == HINGE).sum()),
        "vertices_end": int((cls == END).sum()), "vertices_seam": int((cls == SEAM).sum()),
        "rulings": k, "creases": int(crease.sum()), "seam_edges": int((edge_kind == 2).sum()), "closed_chains": closed_chains,
        "regions": int(nreg), "strips": int(is_strip.sum()), "patches": len(patches),
        "planar_polygons": int(nreg - is_strip.sum()),
        "strip_area_share": float(areas[strip_faces].sum() / total),
        "patch_area_share": float(areas[face_patch >= 0].sum() / total),
        "rulings_in_patches": int(len({r for pa in patches for r in pa["rulings"]})),
    }
    return StripData(dihedral_tol=tol, vertex_class=cls, edge_bent=bent, edge_kind=edge_kind, face_region=region,
                     face_patch=face_patch, region_is_strip=is_strip, rulings=rulings, ruling_regions=rreg,
                     ruling_straightness=straight, ruling_length=length, ruling_dihedral=np.asarray(rdih, float),
                     ruling_crease=crease, patches=patches,
                     strip_planarity=np.asarray(strip_planarity), strip_region_planarity=np.asarray(strip_region_planarity),
                     closed_chains=closed_chains, stats=stats)


def patch_rails(V, data: StripData, patch: dict) -> tuple[np.ndarray, np.ndarray]:
    """The two rails of a patch: ``(A, B)``, each ``(k,3)``, the oriented ruling end points in order."""
    V = np.asarray(V, float)
    A, B = [], []
    for r, flip in zip(patch["rulings"], patch["reversed"]):
        c = data.rulings[r]
        a, b = (c[-1], c[0]) if flip else (c[0], c[-1])
        A.append(V[a])
        B.append(V[b])
    return np.asarray(A), np.asarray(B)
