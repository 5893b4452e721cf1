"""Small handles before coarsening: a tunnel far smaller than the coarse edge is closed (genus 0,
nothing else changed, the surface moved by less than the ball), a torus's handle is kept, a mesh of
genus 0 is returned as it is."""

from itertools import pairwise

import numpy as np
import trimesh

from pipeline.geometry.core.distance import hausdorff_distance
from pipeline.geometry.core.quantities import face_normals
from pipeline.geometry.core.topology import orient_consistently, topology_signature
from pipeline.geometry.remeshing.handles import (ball_euler_characteristics, ball_faces, ball_seeds,
                                                 close_small_handles, closes_locally, geodesic_balls,
                                                 handle_patch, replace_by_disks)


def sphere_with_a_small_handle(subdivisions=4, gap=0.15, lift=0.06, rings=3):
    """A unit icosphere with a thin tube (triangular cross-section, ``rings`` rings) arching ``lift``
    above the surface between two faces ``gap`` apart (a few edges): genus 1, the handle about 0.2
    across. Returns ``(V, F)``, outward."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    c = V[F].mean(axis=1)
    f1 = int(np.argmax(c[:, 2]))
    f2 = int(np.argmin(np.linalg.norm(c - (c[f1] + [gap, 0, 0]), axis=1)))
    keep = np.ones(len(F), dtype=bool)
    keep[[f1, f2]] = False
    up = c[f1] / np.linalg.norm(c[f1])
    ends = [F[f1], F[f2][::-1]]
    t = np.arange(1, rings + 1) / (rings + 1)
    rings_V = [(1 - s_) * V[ends[0]] + s_ * V[ends[1]] + lift * np.sin(np.pi * s_) * up for s_ in t]
    ids = [ends[0]] + [len(V) + 3 * k + np.arange(3) for k in range(rings)] + [ends[1]]
    tube = [[r0[i], r0[(i + 1) % 3], r1[(i + 1) % 3]] for r0, r1 in pairwise(ids) for i in range(3)]
    tube += [[r0[i], r1[(i + 1) % 3], r1[i]] for r0, r1 in pairwise(ids) for i in range(3)]
    V2 = np.concatenate([V] + rings_V)
    F2, _ = orient_consistently(np.concatenate([F[keep], np.asarray(tube, dtype=np.int64)]))
    if np.einsum("ij,ij->", V2[F2].mean(axis=1), face_normals(V2, F2)) < 0:
        F2 = np.ascontiguousarray(F2[:, ::-1])
    return V2, F2


def test_the_small_handle_is_closed_and_nothing_else_changes():
    V, F = sphere_with_a_small_handle()
    assert topology_signature(F, len(V)) == (True, True, 0, 1, 1)
    V2, F2, report = close_small_handles(V, F, radius=0.25)
    assert report["handles_closed"] == 1 and 0 < report["handle_radius_max_closed"] <= 0.25
    assert topology_signature(F2, len(V2)) == (True, True, 0, 0, 1)
    # the patch holding the tube became a fan: far from it the faces are the input's, and the surface
    # moved by less than the ball's radius
    far = np.linalg.norm(V[F].mean(axis=1) - [0.075, 0, 1], axis=1) > 0.5
    assert {tuple(f) for f in V[F[far]].reshape(-1, 9).round(12).tolist()} <= \
        {tuple(f) for f in V2[F2].reshape(-1, 9).round(12).tolist()}
    assert hausdorff_distance(V, F, V2, F2) < 0.25
    assert len(F2) < len(F)


def test_a_large_handle_and_a_sphere_are_kept():
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    V, F = np.asarray(torus.vertices), np.asarray(torus.faces, dtype=np.int64)
    assert topology_signature(F, len(V))[3] == 1
    V2, F2, report = close_small_handles(V, F, radius=0.25)
    assert V2 is V and F2 is F and report == {"handles_closed": 0, "handle_radius_max_closed": 0.0}
    s = trimesh.creation.icosphere(subdivisions=3)
    Vs, Fs = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    Vs2, Fs2, report = close_small_handles(Vs, Fs, radius=0.25)
    assert Vs2 is Vs and Fs2 is Fs and report["handles_closed"] == 0


def test_ball_euler_characteristics_count_the_faces_edges_and_vertices_inside():
    """Around a vertex of an icosphere the ball holding its star is a disk (χ = 1), the ball that
    holds everything is the sphere (χ = 2), and an empty ball counts 0."""
    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces, dtype=np.int64)
    star = np.unique(F[(F == 0).any(axis=1)])
    ball = np.concatenate([np.zeros(len(star), dtype=np.int64), np.ones(len(V), dtype=np.int64)])
    vertex = np.concatenate([star, np.arange(len(V))])
    b, f = ball_faces(F, len(V), ball, vertex)
    assert np.bincount(b).tolist() == [int((F == 0).any(axis=1).sum()), len(F)]
    assert ball_euler_characteristics(F, len(V), b, f, 3).tolist() == [1, 2, 0]


def test_geodesic_balls_are_whole_graph_dijkstra_bit_for_bit():
    """The balls run on subgraphs of the vertices near each chunk of seeds; the pairs and distances
    are those of Dijkstra on the whole edge graph."""
    import scipy.sparse as sp
    from scipy.sparse import csgraph
    from pipeline.geometry.core.topology import unique_edges

    V, F = sphere_with_a_small_handle()
    seeds = ball_seeds(V, F, 0.1)
    assert len(seeds) > 128          # more than one chunk
    ball, vertex, distance = geodesic_balls(V, F, seeds, 0.2)
    E, _ = unique_edges(F)
    G = sp.coo_matrix((np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1), (E[:, 0], E[:, 1])), shape=(len(V),) * 2)
    D = csgraph.dijkstra(G.tocsr(), directed=False, indices=seeds, limit=0.2)
    b, v = np.nonzero(np.isfinite(D))
    assert np.array_equal(ball, b) and np.array_equal(vertex, v) and np.array_equal(distance, D[b, v])


def test_a_patch_is_judged_on_its_neighbourhood_as_on_the_whole_mesh():
    """The tube's patch closes (locally and on the whole mesh); a patch that holds no handle, or the
    tube's patch said to hold two, does not."""
    V, F = sphere_with_a_small_handle()
    ball, vertex, distance = geodesic_balls(V, F, np.array([len(V) - 1]), 0.25)
    faces, _, g = handle_patch(F, len(V), len(V) - 1, vertex, distance, 0.25)
    assert g == 1

    def whole(patch, genus):
        V2, F2 = replace_by_disks(V, F, [patch])
        return topology_signature(F2, len(V2)) == (True, True, 0, 1 - genus, 1)

    disk = np.flatnonzero((F == 0).any(axis=1))
    for patch, genus in ((faces, 1), (faces, 2), (disk, 1)):
        assert closes_locally(F, len(V), patch, genus) == whole(patch, genus)
    assert closes_locally(F, len(V), faces, 1) and not closes_locally(F, len(V), disk, 1)
