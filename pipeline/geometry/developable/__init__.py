"""Discrete developability (thesis chapter 7): the per-vertex energies E_comb, E_cov, enhanced E_cov
and their L∞ variants with their gradients (:mod:`.energies`, §7.2 and appendix C), and the
optimisers of the flow (:mod:`.optimize`, §7.3.1)."""
