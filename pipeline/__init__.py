"""devfab pipeline: engine, configuration, cache, CLI and the shared geometry core.

Importing the package pins OpenBLAS's kernel family (see :mod:`pipeline.blaskernels`) before numpy
or scipy load, so the same config and input give the same numbers on every x86-64 machine.
"""

from pipeline.blaskernels import pin_blas_kernels

__version__ = "0.1.0"

pin_blas_kernels()
