"""The seam set of the develop finish: the vertices the seam-aware polish and the snap leave curved,
so that the curvature (Gauss–Bonnet) ends on seam curves rather than on isolated cones.

Not the cut stage's ``seam_vertices`` (the thesis' seam vertices: interior vertices of the developed
mesh whose energy exceeds ε, optionally smoothed, the terminals of the cut graph): this set is fixed
once on the flowed mesh before the finish, adds the spikes the covariance energy misses (|K| above
a threshold), and drops small groups.
"""

from __future__ import annotations

import numpy as np

from pipeline.geometry.core.quantities import angle_defect
from pipeline.geometry.core.topology import graph_components, unique_edges
from pipeline.geometry.developable.energies import energy

__all__ = ["induced_edges", "finish_seam_mask", "thin_seam_mask"]


def induced_edges(F: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(k,2)``: the unique edges of ``F`` whose two end points are both in ``mask (n,) bool``."""
    E, _ = unique_edges(F)
    return E[mask[E[:, 0]] & mask[E[:, 1]]]


def finish_seam_mask(V: np.ndarray, F: np.ndarray, name: str, energy_threshold: float,
                     defect_threshold: float = 0.0, min_size: int = 1, thin: bool = False) -> np.ndarray:
    """``(n,) bool``: the seam vertices of the flowed mesh ``(V, F)`` that the develop finish exempts
    from the defect penalty and from the snap.

    A vertex is a seam vertex when its per-vertex energy ``name`` is ≥ ``energy_threshold`` (the
    vertices the flow could not make hinges: where the Gauss image is wide, i.e. where the
    curvature sits, §7.2.4), or when |K| ≥ ``defect_threshold`` (if > 0; spikes have a large Gauss
    image of small width, which the covariance energy misses, §7.2.3). Edge-connected groups of
    fewer than ``min_size`` seam vertices are dropped (they would end as isolated cones), unless
    they hold at least as much curvature as a group of ``min_size`` vertices at the defect
    threshold, Σ|K| ≥ ``min_size · defect_threshold``: by Gauss–Bonnet such a cone cannot be made
    flat without crumpling the stars around it (the hinge finish, the snap), so it stays.

    ``thin``: then thin the set to curves one vertex wide (:func:`thin_seam_mask`, weakest energy
    peeled first), so the curvature ends on thin curves the cut can follow without zigzagging
    across a band.

    The cut stage's ``seam_vertices`` is a different set (see the module docstring).
    """
    n = len(V)
    e = energy(name, V, F)[0]
    S = e >= energy_threshold
    K = np.abs(angle_defect(V, F))
    if defect_threshold > 0:
        S |= K >= defect_threshold
    if min_size > 1 and S.any():
        labels = graph_components(n, induced_edges(F, S))[1]
        size = np.bincount(labels[S], minlength=n)
        kept = size[labels] >= min_size
        if defect_threshold > 0:
            kept |= np.bincount(labels[S], weights=K[S], minlength=n)[labels] >= min_size * defect_threshold
        S &= kept
    if thin and S.any():
        S = thin_seam_mask(F, S, e)
    return S


def thin_seam_mask(F: np.ndarray, S: np.ndarray, priority: np.ndarray, max_passes: int = 50) -> np.ndarray:
    """Thin the vertex set ``S (n,) bool`` of the mesh ``F`` to curves one vertex wide, keeping its
    connectivity and its curve ends: a vertex of ``S`` with a neighbour outside ``S`` is dropped when
    its neighbours in ``S`` form one connected run of at least two vertices along its link (the ring
    of its opposite edges), so dropping it disconnects nothing and shortens no curve; vertices of
    lower ``priority`` (n,) go first, passes repeat until nothing changes. Boundary vertices of the
    mesh are kept. Returns the thinned mask.

    A Python loop over the band's vertices (a few hundred on a 6k-face mesh, each test a handful of
    link edges): it is sequential by nature, each drop changes its neighbours' tests."""
    S = np.asarray(S, dtype=bool).copy()
    n = len(S)
    faces_of = [[] for _ in range(n)]
    cand = np.flatnonzero(S)
    on = np.zeros(n, dtype=bool)
    on[cand] = True
    for f in np.flatnonzero(on[F].any(axis=1)).tolist():
        for v in F[f].tolist():
            if on[v]:
                faces_of[v].append(f)
    E, fe = unique_edges(F)
    boundary = np.zeros(n, dtype=bool)
    cnt = np.bincount(fe.ravel(), minlength=len(E))
    boundary[E[cnt == 1].ravel()] = True
    order = cand[np.argsort(priority[cand], kind="stable")]
    for _ in range(max_passes):
        changed = False
        for v in order.tolist():
            if not S[v] or boundary[v]:
                continue
            link = [tuple(x for x in F[f].tolist() if x != v) for f in faces_of[v]]
            ring = {x for edge in link for x in edge}
            inside = [x for x in ring if S[x]]
            if len(inside) < 2 or len(inside) == len(ring):
                continue
            parent = {x: x for x in inside}

            def root(x):
                while parent[x] != x:
                    parent[x] = parent[parent[x]]
                    x = parent[x]
                return x

            for a, b in link:
                if S[a] and S[b]:
                    parent[root(a)] = root(b)
            if len({root(x) for x in inside}) == 1:
                S[v] = False
                changed = True
        if not changed:
            break
    return S
