"""The mesh core: combinatorics (:mod:`.topology`), per-face/corner/vertex/edge geometry
(:mod:`.quantities`), the cached mesh object (:mod:`.mesh`), closest points and Hausdorff distance
(:mod:`.distance`), 4-1 subdivision (:mod:`.subdivision`) and the topology and quality summary of a
mesh (:mod:`.report`). Every other sub-package takes its primitives from here; nothing here imports
another geometry sub-package."""
