"""One BLAS thread per process for the commands and the nodes (set before numpy loads).

The filter's matrix products are small (tens of rows); OpenBLAS's default of a
thread per core spins those threads against every other process on a shared
onboard computer: on the 2-core test machine with other work running, one
thread made ``estimate`` 1.9x cheaper in CPU and 2.3x faster in wall time.
A value the user set (``OPENBLAS_NUM_THREADS`` …) is kept.
"""
import os

VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads(n: int = 1) -> None:
    for var in VARIABLES:
        os.environ.setdefault(var, str(n))
