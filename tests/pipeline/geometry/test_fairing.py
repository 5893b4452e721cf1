"""Outline fairing (flatten step 8): a zigzag seam across a flat sheet gets smoother, the surface and
the guarantees of the net (disks, no overlap, stretch) are kept, cones stay on the seam, and the
gain each move claims is the drop of the outline turn it makes."""

import copy

import numpy as np
import pytest
from scipy.spatial import Delaunay

from pipeline.geometry.core.quantities import angle_defect, face_areas
from pipeline.geometry.core.topology import edge_faces, unique_edges
from pipeline.geometry.parameterization import fairing
from pipeline.geometry.parameterization.metrics import outline_turning
from pipeline.geometry.parameterization.overlap import piece_overlap
from pipeline.geometry.parameterization.pieces import split_vertices
from pipeline.geometry.parameterization.refine import RefineSettings, cut_state

SETTINGS = RefineSettings(method="bff", remove_overlaps=True, max_splits=10, overlap_tolerance=1e-6,
                          min_piece_faces=5, reglue_cracks=False, crack_tolerance=0.03, cut_cones_above=None,
                          max_boundary_angle_deg=360.0, extend_tips_above_deg=0.5, tip_extensions=0,
                          stuck_boundary_angle_deg=350.0, crack_angle_tolerance=0.05, stretch_limit=1.05,
                          max_stretch_cuts=0)


def lattice_sheet(n=16, lift=None):
    """A flat sheet of near-equilateral triangles (a jittered triangular lattice, so edge paths cannot
    run straight in most directions); ``lift`` (index, height) raises one vertex into a cone."""
    rng = np.random.default_rng(3)
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    xy = np.stack([i + 0.5 * (j % 2), j * np.sqrt(3) / 2], axis=-1).reshape(-1, 2).astype(float)
    xy += rng.uniform(-0.08, 0.08, xy.shape)
    F = Delaunay(xy).simplices.astype(np.int64)
    a, b, c = xy[F[:, 0]], xy[F[:, 1]], xy[F[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    F[cross < 0] = F[cross < 0][:, [0, 2, 1]]
    V = np.c_[xy, np.zeros(len(xy))]
    if lift is not None:
        V[lift[0], 2] = lift[1]
    return V, F


def zigzag_net(V, F, slope=0.37, offset=3.0):
    """Cut the sheet along the edges between faces on either side of the line y = slope·x + offset
    (by centroid): a staircase seam between two pieces. Returns the solved CutState."""
    cen = V[F].mean(axis=1)
    side = cen[:, 1] < slope * cen[:, 0] + offset
    E, fe = unique_edges(F)
    f_of = edge_faces(F, (E, fe))       # an edge is cut when its two faces lie on different sides
    two = (f_of[:, 0] >= 0) & (f_of[:, 1] >= 0)
    cut = np.zeros(len(E), dtype=bool)
    cut[two] = side[f_of[two, 0]] != side[f_of[two, 1]]
    Fc, parent = split_vertices(F, cut, E, fe)
    state = cut_state(V[parent], Fc, parent, None, SETTINGS)
    state.solve()
    return state


def turn_stats(state):
    t, junction = outline_turning(state.uv, state.layout, state.src)
    plain = t[~junction]
    return plain.mean(), (plain > 30).mean()


def seam_turn_sum(state):
    """Σ |turn| (rad, 3-D angle sums) over the boundary rows whose vertex is glued (not the sheet's rim)."""
    lay = state.layout
    t = fairing.outline_turns_3d(state.V, state.F, lay)
    glued = np.zeros(len(state.origin), dtype=bool)
    glued[lay.bedges[lay.partner >= 0].ravel()] = True
    return float(np.abs(t[glued[lay.bedges[:, 0]]]).sum())


def check_net(state):
    """Every piece overlap-free, no flipped triangle, within the stretch limit."""
    lay = state.layout
    for p in range(lay.n_pieces):
        ov = piece_overlap(state.uv, state.F[lay.piece == p], lay.loops[p])
        assert ov["overlap_area"] <= 1e-9 * ov["area"] and len(ov["flipped"]) == 0
    assert state.stretch.max() <= SETTINGS.stretch_limit


@pytest.mark.parametrize("flip", [0.0, 5.0])
def test_zigzag_seam_on_a_flat_sheet_gets_smoother_and_the_surface_is_unchanged(flip):
    V, F = lattice_sheet()
    state = zigzag_net(V, F)
    before_mean, before_share = turn_stats(state)
    src_faces_before = np.sort(state.src[state.F], axis=1)
    pieces = state.layout.n_pieces
    moved = fairing.fair_outlines(state, SETTINGS.stretch_limit, 1e-6, 0.05, 90.0, max_fan=3, min_faces=5,
                                  flip_max_deg=flip)
    after_mean, after_share = turn_stats(state)
    assert moved > 0
    assert after_mean < 0.8 * before_mean and after_share < before_share
    assert state.layout.n_pieces == pieces == 2
    check_net(state)
    # the surface: same vertex positions, same area, every face still in the sheet's plane
    Fw = state.src[state.F]
    assert np.array_equal(np.unique(Fw), np.unique(F))
    assert np.isclose(face_areas(V, Fw).sum(), face_areas(V, F).sum(), rtol=1e-12)
    if flip == 0.0:     # without flips the faces are the same triangles, only their pieces changed
        assert np.array_equal(np.unique(src_faces_before, axis=0), np.unique(np.sort(Fw, axis=1), axis=0))


def test_each_move_lowers_the_outline_turn_by_its_gain():
    V, F = lattice_sheet()
    state = zigzag_net(V, F)
    moves = fairing.tooth_moves(state, state.layout, 0.05, 90.0, max_fan=3, min_faces=5)
    assert moves
    best = moves[0]
    before = seam_turn_sum(state)
    trial = copy.deepcopy(state)
    fairing.apply_moves(trial, [best])
    trial.solve()
    assert trial.layout.n_pieces == 2
    assert np.isclose(before - seam_turn_sum(trial), best.gain, atol=1e-9)
    # the moves chosen together share no face and no seam vertex
    faces = [f for t in moves for f in t.faces]
    assert len(faces) == len(set(faces))


def test_a_cone_on_the_seam_stays_on_the_seam():
    V0, F = lattice_sheet()
    state0 = zigzag_net(V0, F)
    # the apexes of the teeth the fairing would move on the flat sheet, lifted: each becomes a cone
    apex = np.array([int(state0.src[t.b]) for t in fairing.tooth_moves(state0, state0.layout, 0.05, 90.0,
                                                                       max_fan=3, min_faces=5)])
    assert len(apex) > 3
    V = V0.copy()
    V[apex, 2] = 0.3
    K = np.abs(angle_defect(V, F))
    assert (K[apex] > 0.05).all()
    state = zigzag_net(V, F)
    fairing.fair_outlines(state, None, 1e-6, 0.05, 90.0, max_fan=3, min_faces=5, flip_max_deg=5.0)
    on_seam = np.zeros(len(V), dtype=bool)
    on_seam[state.src[state.layout.bedges.ravel()]] = True
    assert on_seam[apex].all()
    assert not any(int(state.src[t.b]) in set(apex.tolist())
                   for t in fairing.tooth_moves(state, state.layout, 0.05, 90.0, max_fan=3, min_faces=5))


def test_no_move_welds_seam_edges_that_fold_more_than_the_limit():
    V0, F = lattice_sheet()
    # bend the sheet about the line of the cut so the seam edges fold
    V = V0.copy()
    d = V[:, 1] - (0.37 * V[:, 0] + 3.0)
    V[:, 2] = np.where(d > 0, d * np.tan(np.deg2rad(40.0)), 0.0)
    state = zigzag_net(V, F)
    lay = state.layout
    from pipeline.geometry.core.quantities import dihedral_angles
    Fw = state.src[state.F]
    E, fe = unique_edges(Fw)
    fold = np.degrees(np.abs(dihedral_angles(V, Fw, (E, fe))))
    n = len(V)
    seam = lay.bedges[lay.partner >= 0]
    sk = np.minimum(state.src[seam[:, 0]], state.src[seam[:, 1]]) * n + np.maximum(state.src[seam[:, 0]], state.src[seam[:, 1]])
    seam_fold = fold[np.isin(E[:, 0] * n + E[:, 1], sk)]
    assert seam_fold.max() > 5.0
    free = fairing.tooth_moves(state, lay, 10.0, 180.0, max_fan=3, min_faces=5)
    assert free
    limit = 0.5 * seam_fold[seam_fold > 1.0].min()
    # every move welds two seam edges; with a limit below every fold but the flat ones, the moves that
    # are left weld flat seam edges only
    for t in fairing.tooth_moves(state, lay, 10.0, limit, max_fan=3, min_faces=5):
        for (x, _), (y, _) in ((t.weld[0], t.weld[1]), (t.weld[1], t.weld[2])):
            k = min(state.src[x], state.src[y]) * n + max(state.src[x], state.src[y])
            assert fold[np.flatnonzero(E[:, 0] * n + E[:, 1] == k)[0]] <= limit


def welded_positions(state, n):
    Vw = np.zeros((n, 3))
    Vw[state.src] = state.V
    return Vw


def test_relaxed_seam_on_a_flat_sheet_gets_smoother_stays_in_the_sheet_and_makes_no_cone():
    V, F = lattice_sheet()
    state = zigzag_net(V, F)
    fairing.fair_outlines(state, SETTINGS.stretch_limit, 1e-6, 0.05, 90.0, max_fan=3, min_faces=5)
    before_mean, _ = turn_stats(state)
    moved = fairing.fair_positions(state, SETTINGS.stretch_limit, 1e-6, 45.0, 1e-3, 1e-3, sweeps=8)
    after_mean, _ = turn_stats(state)
    assert moved > 0 and after_mean < 0.9 * before_mean
    assert state.layout.n_pieces == 2
    check_net(state)
    Vw = welded_positions(state, len(V))
    Fw = state.src[state.F]
    assert np.abs(Vw[:, 2]).max() == 0.0                      # still in the sheet's plane
    assert np.isclose(face_areas(Vw, Fw).sum(), face_areas(V, F).sum(), rtol=1e-12)   # no face folded over
    assert np.abs(Vw - V).max() > 0.05                         # something did move
    K = np.abs(angle_defect(Vw, Fw))
    assert K.max() < 1e-9                                      # a flat sheet stays flat everywhere


def test_relaxed_vertices_stay_on_the_old_surface_within_the_deviation():
    from pipeline.geometry.core.distance import closest_points_on_mesh, hausdorff_distance

    V, F = lattice_sheet()
    V[:, 2] = 0.6 * np.sin(V[:, 0] / 2.5) * np.cos(V[:, 1] / 4.0)     # a bumpy sheet
    state = zigzag_net(V, F)
    dev = 0.01
    moved = fairing.fair_positions(state, None, 1e-6, 45.0, 10.0, dev, sweeps=1)
    assert moved > 0
    Vw = welded_positions(state, len(V))
    hit = np.flatnonzero(np.linalg.norm(Vw - V, axis=1) > 0)
    assert len(hit) == moved                                   # one sweep: each vertex moved once
    Q = closest_points_on_mesh(V, F, Vw[hit])[0]
    assert np.linalg.norm(Q - Vw[hit], axis=1).max() < 1e-12   # each on the old surface
    assert hausdorff_distance(Vw, state.src[state.F], V, F, dense=True) <= 1.5 * dev
    # and with a tighter deviation, fewer vertices qualify
    tight = zigzag_net(V, F)
    assert fairing.fair_positions(tight, None, 1e-6, 45.0, 10.0, 0.05 * dev, sweeps=1) < moved


def test_the_flatten_stage_fairs_the_outlines_when_asked(tmp_path):
    from pipeline.artifacts import MeshArtifact
    from pipeline.engine import StageContext
    from stages import flatten

    V, F = lattice_sheet()
    state = zigzag_net(V, F)
    art = MeshArtifact(V=state.V, F=state.F, vertex_fields={"source_vertex": state.src})
    out = {}
    for on in (False, True):
        # (a seam across a flat sheet would be zipped shut or joined again: both off here)
        cfg = flatten.Config(fair_outlines=on, min_piece_faces=5, reglue_cracks=False, join_pieces=False)
        out[on] = flatten.run({"cut": art}, cfg,
                              StageContext(workdir=tmp_path, quiet=True)).metrics
    assert flatten.Config().fair_outlines is True     # on by default since the nester changed (decisions)
    assert out[False]["outline_fans_moved"] == 0 and out[True]["outline_fans_moved"] > 0
    assert out[True]["seam_vertex_moves"] > 0
    assert out[True]["outline_turn_mean_deg"] < 0.7 * out[False]["outline_turn_mean_deg"]
    assert out[True]["pieces"] == out[False]["pieces"] == 2
    assert out[True]["overlap_area_fraction"] == 0 and out[True]["stretch_max"] <= 1.05
