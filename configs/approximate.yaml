# Approximate a scanned or organic shape by a nearby piecewise developable mesh (issue 4).
# coarsen to ~1.5k faces, flow a little at that scale (the rough shape), 4-1 subdivide to ~6k and
# flow on (seams sharpen), then a polishing round that also pulls the nearly flat vertices
# (|K| < 0.05 rad) to zero angle defect, and a final least-motion snap of every vertex with
# |K| < 0.01 onto K = 0. The orientation penalty keeps faces from turning over (thin ears, tips);
# the fidelity term (both ways: flowed vertices onto the input, input vertices onto the result)
# only acts beyond 1 % of the diagonal.
name: approximate

coarsen:
  target_faces: 1500
  remesh_iterations: 8

develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 60}
    - {energy: cov, optimizer: lbfgs, max_iterations: 300, subdivide_before: true}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, defect_weight: 1000, defect_cutoff: 0.05}
  min_angle_deg: 3.0
  orientation_weight: 10
  orientation_limit_deg: 60
  fidelity: 1.0e+7
  fidelity_tolerance: 0.01
  snap_cutoff: 0.01
  snap_iterations: 30

cut:
  epsilon: 0.01             # seam tolerance on the final per-vertex energy
