"""Remeshing: quadric decimation and isotropic remeshing to a clean coarse mesh (:mod:`.remesh`),
and the small-angle repair (cap flips, needle collapses) that runs after every flow step
(:mod:`.small_angles`)."""
