"""One BLAS thread per process.

The stack's linear algebra is many small problems (a pose refinement, a local bundle
adjustment's sparse solves, 3x3 and 4x4 products): OpenBLAS threads add nothing there, and on
the chair's two cores they spin beside the control loop and the localizers. Measured on the
quick demo route's slam map under load: local bundle adjustment 31.4 s with OpenBLAS's
default threads, 7.2 s with one (``benchmarks/demo_slam_maps.py``).
"""

from __future__ import annotations

import numpy.linalg
import scipy.linalg
from threadpoolctl import threadpool_limits

#: numpy and scipy each bring their own OpenBLAS; a limit reaches only the libraries loaded
#: when it is set, so both are imported here first.
_BLAS_USERS = (numpy.linalg, scipy.linalg)


def single_threaded_blas() -> None:
    """Limit numpy's and scipy's BLAS libraries in this process to one thread (for good)."""
    threadpool_limits(limits=1, user_api="blas")
