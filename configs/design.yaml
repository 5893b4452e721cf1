# Form finding from a coarse cage (thesis §7.3.4, Figure 7.21): flow a sketched ~100-face mesh to a
# piecewise developable design, 4-1 subdividing three times (99 -> 396 -> 1584 -> 6336 faces).
# The combinatorial energy shapes the coarse phase, the covariance energy the fine ones (as for
# Figure 7.21). The cage is a sketch, not a target: the fidelity leash only stops the flow from
# collapsing the design (a flat disc is developable too), it is free within 2.4 % of the diagonal
# (the design then stays within 2.5 %). After the paper's flow the seams are fixed (cov energy >=
# 0.007 or |K| >= 0.03, groups of >= 5) and the hinge finish makes every other vertex a flat hinge,
# as in configs/approximate.yaml (seams' nearly flat vertices pulled flat, stuck clusters released
# as cones). The coarsen stage only cleans the cage (target_faces: null keeps the input's resolution).
name: design
input: data/vase_cage.obj

coarsen:
  target_faces: null
  remesh_iterations: 0

develop:
  rounds:
    - {energy: comb, optimizer: lbfgs, max_iterations: 60}
    - {energy: cov, optimizer: lbfgs, max_iterations: 100, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 100, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 100, subdivide_before: true}
  min_angle_deg: 3.0
  orientation_weight: 10
  fidelity: 1.0e+6           # a loose leash: only where the design drifts > 2.4 % of the diagonal from the cage
  fidelity_tolerance: 0.024
  seam_min_size: 5
  finish: hinge
  hinge_iterations: 200
  hinge_cg_iterations: 30
  hinge_flat_seam_cutoff: 0.003
  hinge_release_iterations: 200
  snap_seam_energy: 0.007
  snap_seam_defect: 0.03

strips:
  trace_max_deviation: 1.5e-3   # traced strips within 0.15 % of the diagonal of the mesh (0.3 mm at 200 mm)

sheets:                     # the vase's bands unroll into long arcs wider than A4: one sheet each
  oversize: own_sheet
