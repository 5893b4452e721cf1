"""Splitting a piece in two (pipeline.geometry.parameterization.splitting): the minimum cut along
creases and seams, its Voronoi fallback, and the properties every split keeps (two disks, each with
its seed, both at least min_faces)."""

import networkx as nx
import numpy as np
import pytest

from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.parameterization.pieces import interior_corner_pairs
from pipeline.geometry.parameterization.splitting import (VORONOI, SplitRule, cut_costs, dual_edges, is_disk,
                                                          min_cut_side, split_piece)
from tests.pipeline.geometry.test_bff import cone_rays, cut_cone, flat_disk


def grid_strip(nx_=40, ny=10, fold_at=None, fold_deg=90.0):
    """A unit-spaced nx_ × ny grid of the plane z = 0 (each square in two triangles, the diagonals
    alternating so no straight line but the grid lines runs along edges), folded by ``fold_deg`` about
    the grid line x = ``fold_at`` (None: flat). Returns (V, F)."""
    x, y = np.meshgrid(np.arange(nx_ + 1, dtype=float), np.arange(ny + 1, dtype=float), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], axis=1)
    idx = lambda i, j: i * (ny + 1) + j  # noqa: E731
    F = []
    for i in range(nx_):
        for j in range(ny):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            F += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    if fold_at is not None:
        t = np.deg2rad(fold_deg)
        far = V[:, 0] > fold_at
        dx = V[far, 0] - fold_at
        V[far, 0], V[far, 2] = fold_at + dx * np.cos(t), dx * np.sin(t)
    return V, np.asarray(F, dtype=np.int64)


def folded_end_seeds(V, F):
    """The far end faces of a folded strip: the flat face of smallest centroid x and the face of
    largest centroid z (the end of the folded part)."""
    c = V[F].mean(axis=1)
    return int(np.argmin(np.where(c[:, 2] == 0, c[:, 0], np.inf))), int(np.argmax(c[:, 2]))


def cut_edges(F, side):
    """(k,2) vertex pairs of the interior edges between the two parts."""
    E, fe = unique_edges(F)
    c0, c1, e = interior_corner_pairs(fe)
    return E[e[side[c0 // 3] != side[c1 // 3]]]


def cut_length(V, F, side) -> float:
    C = cut_edges(F, side)
    return float(np.linalg.norm(V[C[:, 1]] - V[C[:, 0]], axis=1).sum())


def assert_valid_split(F, side, seeds, min_faces):
    assert side is not None
    assert not side[seeds[0]] and side[seeds[1]]
    assert min(side.sum(), (~side).sum()) >= min_faces
    assert is_disk(F[side]) and is_disk(F[~side])


def test_min_cut_follows_the_crease_of_a_folded_strip():
    """A strip folded by 90° about the grid line x = 16 (of 40): the seeds at its two ends are split
    exactly along the crease — every cut edge is a crease edge and every crease edge is cut — while
    the Voronoi split cuts at the middle, across flat faces."""
    V, F = grid_strip(fold_at=16.0)
    seeds = folded_end_seeds(V, F)
    side = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20)
    assert_valid_split(F, side, seeds, 20)
    on_crease = lambda C: np.isclose(V[C, 0], 16.0).all(axis=1) & np.isclose(V[C, 2], 0.0).all(axis=1)  # noqa: E731
    C = cut_edges(F, side)
    assert on_crease(C).all() and len(C) == 10
    vor = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20, rule=VORONOI)
    assert_valid_split(F, vor, seeds, 20)
    assert not on_crease(cut_edges(F, vor)).any()


def test_min_cut_follows_a_seam_given_as_cheap():
    """On a flat strip a column of edges named as seam edges takes the cut, like a crease."""
    V, F = grid_strip()
    c = V[F].mean(axis=1)
    seeds = (int(np.argmin(c[:, 0])), int(np.argmax(c[:, 0])))
    seam_x = 23.0
    side = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20,
                       seam_edges=lambda E: np.isclose(V[E, 0], seam_x).all(axis=1))
    assert_valid_split(F, side, seeds, 20)
    C = cut_edges(F, side)
    assert np.isclose(V[C, 0], seam_x).all()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_min_cut_on_a_flat_disk_is_no_longer_than_the_voronoi_cut(seed):
    P, F = flat_disk(n=400, seed=seed)
    V = np.c_[P, np.zeros(len(P))]
    c = V[F].mean(axis=1)
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(2)
    u /= np.linalg.norm(u)
    seeds = (int(np.argmin(c[:, :2] @ u)), int(np.argmax(c[:, :2] @ u)))
    mc = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20)
    vor = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20, rule=VORONOI)
    assert_valid_split(F, mc, seeds, 20)
    assert_valid_split(F, vor, seeds, 20)
    assert cut_length(V, F, mc) <= cut_length(V, F, vor) * (1 + 1e-9)


def test_min_cut_value_matches_networkx():
    """The cost of the cut :func:`min_cut_side` returns equals the minimum cut value networkx finds on
    the same graph (float capacities; the integer scaling rounds by at most a few parts in 10⁹ per
    edge), on a crumpled (non-flat) disk with crease costs."""
    P, F = flat_disk(n=300, seed=3)
    rng = np.random.default_rng(3)
    V = np.c_[P, 0.15 * rng.standard_normal(len(P))]
    g0, g1, length, bend, seam = dual_edges(V, F, np.arange(len(F)))
    cost = cut_costs(length, bend, seam, SplitRule(crease_deg=20.0, crease_cost=0.1))
    assert (cost < length).any() and (cost == length).any()
    diff = V[F].mean(axis=1)[:, 0]            # any function will do: fixed sets diff ≤ −w, diff ≥ w
    w = 0.4
    side = min_cut_side(g0, g1, cost, diff, w)
    assert side[diff <= -w].all() and not side[diff >= w].any()
    ours = cost[side[g0] != side[g1]].sum()
    G = nx.Graph()
    node = lambda f: "s" if diff[f] <= -w else ("t" if diff[f] >= w else int(f))  # noqa: E731
    for a, b, c in zip(g0.tolist(), g1.tolist(), cost.tolist()):
        u, v = node(a), node(b)
        if u != v:
            G.add_edge(u, v, capacity=G[u][v]["capacity"] + c if G.has_edge(u, v) else c)
    ref, _ = nx.minimum_cut(G, "s", "t")
    assert ours == pytest.approx(ref, rel=1e-6)


def test_min_cut_falls_back_to_the_voronoi_split_when_a_part_would_be_too_small():
    """Folded at x = 16 of 40, the crease cut leaves 40 % of the faces on one side; with min_faces 45 %
    of them the min cut cannot be used (in either band) and the balanced level-set split is returned."""
    V, F = grid_strip(fold_at=16.0)
    seeds = folded_end_seeds(V, F)
    m = int(0.45 * len(F))
    side = split_piece(V, F, np.arange(len(F)), seeds, min_faces=m)
    vor = split_piece(V, F, np.arange(len(F)), seeds, min_faces=m, rule=VORONOI)
    assert_valid_split(F, side, seeds, m)
    assert np.array_equal(side, vor)


@pytest.mark.parametrize("rule", [SplitRule(), VORONOI], ids=["mincut", "voronoi"])
def test_split_of_an_overlapping_cone_gives_two_disks_with_their_seeds(rule):
    """An excess cone (its net overlaps itself), split between faces far apart: both rules give two
    disks of at least min_faces, each with its seed; a piece too small for two parts is not split."""
    V, F, _ = cut_cone(cone_rays(k=48, half_angle=1.2, wave=0.6, waves=4), np.linspace(0.3, 2.0, 8))
    rng = np.random.default_rng(0)
    for _ in range(5):
        seeds = tuple(int(s) for s in rng.choice(len(F), 2, replace=False))
        side = split_piece(V, F, np.arange(len(F)), seeds, min_faces=20, rule=rule)
        if side is not None:
            assert_valid_split(F, side, seeds, 20)
    assert split_piece(V, F, np.arange(len(F)), (0, 1), min_faces=len(F) // 2 + 1, rule=rule) is None


def test_cut_state_knows_its_seams_after_welding():
    """CutState.seam_edge_mask names the glued edges of the cut mesh it was made from, and still does
    once they are welded inside a piece; no other edge."""
    from pipeline.geometry.parameterization.netedits import glued_pairs_between
    from tests.pipeline.geometry.test_bff import _three_piece_cylinder

    st = _three_piece_cylinder()
    lay = st.solve()
    E, _ = unique_edges(st.F)
    m = st.seam_edge_mask(E)
    be = np.sort(lay.bedges[lay.partner >= 0], axis=1)             # the glued boundary edges
    key = lambda P: P[:, 0] * len(st.origin) + P[:, 1]  # noqa: E731
    assert len(be) == 3 * 6 * 2 and np.array_equal(m, np.isin(key(E), key(be)))
    st.weld(glued_pairs_between(lay, 0, 1))
    E2, fe2 = unique_edges(st.F)
    m2 = st.seam_edge_mask(E2)
    cnt = np.bincount(fe2.ravel(), minlength=len(E2))
    assert (m2 & (cnt == 2)).sum() == 6           # the six welded seam edges, now inside a piece
    assert m2.sum() == 6 + 2 * 12                  # with the two seams still cut (two copies each)
