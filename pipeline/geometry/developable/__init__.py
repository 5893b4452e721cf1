"""Discrete developability (thesis chapter 7) and the develop flow that minimises it (§7.3).

* :mod:`.energies` — the per-vertex energies E_comb, E_cov, enhanced E_cov and their L∞ variants
  with their gradients (§7.2, appendix C);
* :mod:`.optimize` — the optimisers of the flow: fixed step, backtracking, L-BFGS (§7.3.1);
* :mod:`.defect` — the angle defect (7.1) as the flow differentiates it: corner-angle gradients
  (C.3), the defect Jacobian, the interior-vertex mask;
* :mod:`.penalties` — the orientation penalty and the (smoothed |K|) defect penalty;
* :mod:`.fidelity` — the two-sided pull towards the input and its closest-point correspondences;
* :mod:`.guard` — the fold guard that rejects line-search trials turning or folding faces;
* :mod:`.seams` — the seam set of the develop finish (not the cut stage's seam vertices);
* :mod:`.snap` — the least-motion Gauss–Newton snap of nearly flat vertices onto K = 0;
* :mod:`.flow` — the round schedule, its stopping rule and the snap finish;
* :mod:`.metrics` — what the develop stage measures: DAF, where the curvature sits, inverted and
  folded faces, energy totals, flat hinges.
"""
