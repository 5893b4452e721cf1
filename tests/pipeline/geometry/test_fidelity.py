"""The fidelity pull (develop): per-vertex free bands — none inside the input's developable regions —
and gradients that match finite differences with the correspondences (and the surface pull's areas)
held fixed, as the flow holds them between refreshes."""

import numpy as np
import trimesh

from pipeline.geometry.core.distance import MeshDistance
from pipeline.geometry.core.quantities import vertex_areas
import tests.ruled_meshes as rm
from pipeline.geometry.core.topology import unique_edges
from pipeline.geometry.developable.defect import interior_vertex_mask
from pipeline.geometry.developable.fidelity import (Anchor, input_pull, input_tolerances, pull_gauss_newton, sagitta,
                                                    surface_pull)
from pipeline.geometry.developable.hinge import developable_region, developable_surface_region
from tests.gradcheck import central_differences


def _box(subdivisions=3):
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.6))
    V, F = box.vertices, box.faces
    for _ in range(subdivisions):
        V, F = trimesh.remesh.subdivide(V, F)
    return np.asarray(V, float), np.asarray(F, np.int64)


def test_the_free_band_is_zero_inside_developable_regions_only():
    V0, F0 = _box()
    delta = 0.02
    anchor = Anchor(MeshDistance(V0, F0), delta, V0, F0, keep_developable=True)
    region = developable_region(V0, F0)
    assert np.array_equal(anchor.input_tolerance == 0.0, region) and 0 < region.sum() < len(V0)
    assert np.all(anchor.input_tolerance[~region] == delta)
    X = V0 + 0.01 * np.random.default_rng(0).standard_normal(V0.shape)
    anchor.refresh(X)
    # each flowed vertex takes the band of the input vertex nearest its closest point: here its own
    assert np.array_equal(anchor.flowed_tolerance, anchor.input_tolerance)
    plain = Anchor(MeshDistance(V0, F0), delta, V0, F0)
    assert np.all(plain.input_tolerance == delta)


def test_the_sagitta_is_zero_on_a_plane_and_of_the_chords_order_on_a_cylinder():
    """ℓ²κ/8 with κ from dihedral angles over centroid distances: 0 where a box vertex's faces lie in
    one plane, large on its edges, and within 1–4 × ℓ²/(8R) on an irregular cylinder of radius R = 1
    (the centroid distance is shorter than the arc the dihedral spans, so κ runs high). The band is
    that sagitta on the cylinder and 0 in the box's developable region."""
    V, F = rm.random_cylinder(80, 32)
    n = len(V)
    E, _ = unique_edges(F)
    length = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    mean = (np.bincount(E[:, 0], length, n) + np.bincount(E[:, 1], length, n)) / np.bincount(E.ravel(), minlength=n)
    ratio = (sagitta(V, F) / (mean ** 2 / 8))[interior_vertex_mask(F, n)]
    assert 1.0 < np.percentile(ratio, 5) and np.percentile(ratio, 95) < 4.0
    Vb, Fb = _box()
    inside = developable_region(Vb, Fb)
    normals = np.round(trimesh.Trimesh(Vb, Fb, process=False).face_normals, 9)
    corners = np.unique(np.column_stack([Fb.ravel(), np.repeat(normals, 3, axis=0)]), axis=0)
    flat = np.bincount(corners[:, 0].astype(np.int64), minlength=len(Vb)) == 1    # faces of one plane only
    assert flat.sum() > 100 and np.all(sagitta(Vb, Fb)[flat] == 0.0) and np.all(sagitta(Vb, Fb)[~flat] > 0.01)
    # the band: the sagitta on the cylinder (smaller than the tolerance), 0 on the box's faces
    band = input_tolerances(V, F, 1.0, True)
    surface = developable_surface_region(V, F)
    assert np.array_equal(band[surface], np.minimum(1.0, sagitta(V, F)[surface])) and np.all(band[~surface] == 1.0)
    assert np.all(input_tolerances(Vb, Fb, 1.0, True)[inside] == 0.0)
    assert np.all(input_tolerances(V, F, 1.0, False) == 1.0)


def test_the_pulls_gradients_match_finite_differences_with_mixed_bands():
    V0, F0 = _box(subdivisions=1)
    delta = 0.01
    anchor = Anchor(MeshDistance(V0, F0), delta, V0, F0, keep_developable=True)
    anchor.input_tolerance[::3] = 0.0          # more zero bands than the small box's region holds
    rng = np.random.default_rng(1)
    X = V0 + 0.02 * rng.standard_normal(V0.shape)
    anchor.refresh(X)
    assert (anchor.flowed_tolerance == 0).any() and (anchor.flowed_tolerance == delta).any()
    weight = 3.0
    A = vertex_areas(X, F0, kind="barycentric")

    def surface_energy(Y):     # the areas held at X, as the gradient holds them
        d = np.linalg.norm(Y - anchor.P, axis=1)
        return weight * float((A / A.sum()) @ np.maximum(d - anchor.flowed_tolerance, 0.0) ** 2)

    E, G = surface_pull(X, F0, weight, anchor)
    assert np.isclose(E, surface_energy(X))
    assert np.allclose(G, central_differences(surface_energy, X), rtol=1e-5, atol=1e-8)
    E2, G2 = input_pull(X, weight, anchor)
    assert np.allclose(G2, central_differences(lambda Y: input_pull(Y, weight, anchor)[0], X), rtol=1e-5, atol=1e-8)
    assert E > 0 and E2 > 0
    # the Gauss-Newton model is half of both, with the same gradient
    Egn, H, g = pull_gauss_newton(X, F0, weight, anchor)
    assert np.isclose(Egn, 0.5 * (E + E2)) and np.allclose(g, 0.5 * (G + G2), rtol=1e-12, atol=1e-14)
    assert np.allclose(H, np.transpose(H, (0, 2, 1)))
