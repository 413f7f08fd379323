"""One BLAS thread for numpy in the API server; imported by ``backend.app`` before numpy.

Route handlers already run in parallel threads, and OpenBLAS's own threads
contending for the same cores slow the compare bootstrap's matmuls down
(``docs/benchmarks.md``). Has no effect if numpy was imported first.
``ugarl serve`` does not pass the setting on to its workers
(:data:`SET_HERE` tells it whether the variable came from here).
"""

from __future__ import annotations

import os

VAR = "OPENBLAS_NUM_THREADS"
SET_HERE = VAR not in os.environ
os.environ.setdefault(VAR, "1")
