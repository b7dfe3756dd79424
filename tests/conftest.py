"""Test-session settings.

The matrices in these tests are small; with BLAS spreading them over threads on a
2-core machine that runs other work, a small SVD was seen to take ~100x longer.
One BLAS thread per process keeps the suite's time predictable. Set before numpy
is first imported (pytest imports conftest files before the test modules).
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

os.environ.setdefault("MPLBACKEND", "Agg")
