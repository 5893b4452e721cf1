"""Sparse finite-element operators and the smoothing built on them (thesis chapters 5–6): the cotan
Laplacian, the mass matrices and the mixed-FEM Laplacian (biharmonic) energy (:mod:`.laplacian`), the
flat and curved Hessian energies (:mod:`.hessian`), and smoothing of fields and surfaces with them
(:mod:`.smoothing`)."""

from pipeline.geometry.operators.hessian import curved_hessian_energy, hessian_energy
from pipeline.geometry.operators.laplacian import MASS_KINDS, cotan_laplacian, laplacian_energy, mass_matrix

__all__ = ["MASS_KINDS", "cotan_laplacian", "mass_matrix", "laplacian_energy", "hessian_energy",
           "curved_hessian_energy"]
