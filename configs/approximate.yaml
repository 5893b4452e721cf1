name: approximate
coarsen:
  target_faces: 1500
  remesh_iterations: 8
develop:
  rounds:
    - {energy: cov, optimizer: lbfgs, max_iterations: 200}
    - {energy: cov, optimizer: lbfgs, max_iterations: 200, subdivide_before: true}
  min_angle_deg: 3.0
