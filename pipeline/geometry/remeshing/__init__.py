"""Remeshing: from a dense input to a clean coarse mesh, and keeping the flowed mesh clean.

* :mod:`.coarsen` — the coarsen stage's geometry: decimate, remesh isotropically with error-driven
  refinement, clean slivers, verify the topology (:func:`~.coarsen.coarsen_mesh`);
* :mod:`.handles` — handles far smaller than the coarse edge (a scan's tunnels) closed before
  coarsening, which the coarse mesh could only hold folded;
* :mod:`.decimation` — quadric decimation that keeps the topology, and a collapse fallback;
* :mod:`.isotropic` — Botsch–Kobbelt isotropic remeshing, the sizing field, the edge length for a
  face count;
* :mod:`.slivers` — flips, collapses and relaxation of faces with small angles after remeshing;
* :mod:`.edits` — the batched edge edits they are built from (split, collapse, flip on
  independent sets) and the per-batch edge topology;
* :mod:`.relaxation` — tangential relaxation, projection onto the reference surface, guarded
  moves, boundary corners;
* :mod:`.small_angles` — the small-angle repair (cap flips, needle collapses) that runs after every
  step of the developable flow (thesis §7.3.1).
"""
