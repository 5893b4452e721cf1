"""The geometry the stages are built from, one sub-package per concept (imported by ``stages``, never
importing a stage):

* :mod:`~pipeline.geometry.core` — topology, per-element quantities, closest points, subdivision;
  one copy of every primitive (angles, normals, edges, components, boundary loops);
* :mod:`~pipeline.geometry.operators` — cotan Laplacian and mass, the mixed-FEM Laplacian energy,
  flat and curved Hessian energies, smoothing with them (thesis chapters 5–6);
* :mod:`~pipeline.geometry.remeshing` — decimation, isotropic remeshing, small-angle repair;
* :mod:`~pipeline.geometry.developable` — the developability energies and the flow that minimises
  them (thesis §7.2–7.3, appendix C);
* :mod:`~pipeline.geometry.parameterization` — cut graph, BFF and LSCM flattening, edits of the cut
  net, overlap tests (thesis §7.3.3);
* :mod:`~pipeline.geometry.rulings` — ruling lines, traced rulings and planar-quad strips (thesis §7.1).
"""
