"""Environments for the processes the tests start."""

#: One BLAS thread per process: the suite runs a worker per core (pytest-xdist) beside the processes its tests
#: start, and OpenBLAS's threads then fight for the cores (a 17x17 expm took 8 ms instead of 0.1 ms; the Diagnoser
#: FMU's instantiate/free cycle 62 ms instead of 24 ms).  tests/conftest.py sets these for the whole run; a test
#: that starts a process in an environment of its own (to show that the FMU needs nothing from this one) adds them.
ONE_BLAS_THREAD = {var: "1" for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}


def clean_env(home, **extra):
    """A bare environment (``PATH=/usr/bin:/bin``, ``HOME=home``, one BLAS thread) with ``extra`` on top."""
    return {"PATH": "/usr/bin:/bin", "HOME": str(home), **ONE_BLAS_THREAD, **extra}
