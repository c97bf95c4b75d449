"""shearloop simulation server: the particle engine and (later) its Zenoh service.

The engine's parallel kernels (``run.threads``) run on numba's OpenMP threads. Between parallel
regions those threads sleep (``OMP_WAIT_POLICY=PASSIVE``) unless the environment says otherwise:
spinning threads take the cores from the thread with work whenever other processes share the
machine (measured in docs/performance.md, *Both cores*: 2 threads 13x slower than 1 under load with spinning,
0.7-0.8x sleeping). It must be set before numba starts its threads, hence here, at import.
"""
import os as _os

_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
