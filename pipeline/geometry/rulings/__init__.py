"""Rulings of developable surfaces (thesis §7.1): chains of bent edges into ruling lines and strips of
exact discrete developables (:mod:`.edge_strips`), a ruling field and rulings traced over the faces
of approximately developable meshes (:mod:`.tracing`), the patches of planar-quad strips built from
them (:mod:`.traced_strips`), which patches a mesh keeps — edge patches split where a strip folds,
chance alignments dropped, traced patches on the faces left over (:mod:`.patches`) — level-set
rulings of a scalar field (:mod:`.field_patches`), the projection that makes every strip quad planar
(:mod:`.planarize`), and the flat ruling / patch / strip / planar-polygon tables with their quality
metrics (:mod:`.strip_tables`)."""
