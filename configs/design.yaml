# Form finding from a coarse cage (thesis §7.3.4, Figure 7.21): flow a sketched ~100-face mesh to a
# piecewise developable design, 4-1 subdividing three times (99 -> 396 -> 1584 -> 6336 faces).
# The combinatorial energy shapes the coarse phase, the covariance energy the fine ones (as for
# Figure 7.21). The cage is a sketch, not a target: the fidelity leash only stops the flow from
# collapsing the design (a flat disc is developable too), it is free within 3 % of the diagonal.
# After the paper's flow the seams are fixed (cov energy >= 0.007 or |K| >= 0.03, groups of >= 5):
# a short polish pulls every other vertex towards K = 0 (smoothed |K|, seams exempt) and a
# least-motion snap puts them on K = 0 while the seams take up the curvature, so it ends on seam
# curves rather than on isolated cones. The coarsen stage only cleans the cage (target_faces: null
# keeps the input's resolution).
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
    - {energy: cov, optimizer: lbfgs, max_iterations: 40, defect_weight: 10, defect_cutoff: 1.0,
       defect_smoothing: 1.0e-4, seam_energy: 0.007, seam_defect: 0.03}
  min_angle_deg: 3.0
  orientation_weight: 10
  fidelity: 1.0e+6           # a loose leash: only where the design drifts > 3 % of the diagonal from the cage
  fidelity_tolerance: 0.03
  seam_min_size: 5
  snap_cutoff: 1.0
  snap_seam_energy: 0.007
  snap_seam_defect: 0.03
  snap_iterations: 40
  snap_max_move: 0.01

strips:
  trace_max_deviation: 1.5e-3   # traced strips within 0.15 % of the diagonal of the mesh (0.3 mm at 200 mm)

sheets:                     # the vase's bands unroll into long arcs wider than A4: one sheet each
  oversize: own_sheet
