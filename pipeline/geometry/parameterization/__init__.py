"""Cutting and flattening (thesis §7.3.3): the seam vertices of a developed mesh and its cut into
disks through them (:mod:`.seams`) along the cut graph (:mod:`.cutgraph`); the pieces of a cut mesh
and their glued boundary edges (:mod:`.pieces`); Boundary First Flattening (:mod:`.bff`) and LSCM
(:mod:`.lscm`); distortion and overlap of flattened pieces (:mod:`.overlap`); splitting a piece in two
(:mod:`.splitting`); the state of a cut net that re-flattens only what changed (:mod:`.flatstate`);
the edits of the net — cone cuts, crack zipping, merges, overlap splits, stretch cuts
(:mod:`.netedits`) — and the driver that applies them in order (:mod:`.refine`); the measures of the
flattened net (:mod:`.metrics`) and its layout in the plane (:mod:`.layout`)."""
