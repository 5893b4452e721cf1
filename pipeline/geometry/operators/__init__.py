"""Sparse finite-element operators and the smoothing built on them (thesis chapters 5–6): the cotan
Laplacian and mass matrices, the mixed-FEM Laplacian (biharmonic) energy, the flat and curved Hessian
energies (:mod:`.matrices`), and smoothing of fields and surfaces with them (:mod:`.smoothing`)."""

from pipeline.geometry.operators.matrices import (MASS_KINDS, cotan_laplacian, curved_hessian_energy,
                                                  hessian_energy, laplacian_energy, mass_matrix)

__all__ = ["MASS_KINDS", "cotan_laplacian", "mass_matrix", "laplacian_energy", "hessian_energy",
           "curved_hessian_energy"]
