"""Rulings of developable surfaces (thesis §7.1): chains of bent edges into ruling lines and strips of
exact discrete developables (:mod:`.edge_strips`), a ruling field and rulings traced over the faces
of approximately developable meshes (:mod:`.tracing`), and the patches of planar-quad strips built
from them (:mod:`.traced_strips`)."""
