"""Cutting and flattening (thesis §7.3.3): the cut graph that opens every component into a disk
(:mod:`.cutgraph`), Boundary First Flattening and LSCM (:mod:`.bff`), the state of a cut net that
re-flattens only what changed (:mod:`.flatstate`) and the edits of the net — cone cuts, crack
zipping, merges, overlap splits, stretch cuts (:mod:`.netedits`)."""
