"""
OpenBLAS on one thread while the report runs.

The report's matrices are at most ~30×30, so BLAS threads only add overhead; with two worker
processes on two cores their spinning slows the report several-fold (measured:
docs/BENCHMARKS.md).  numpy's and scipy's wheels each bundle their own OpenBLAS, so every
OpenBLAS loaded into the process is found through ``/proc/self/maps`` and set through its
C API with ctypes; where that file does not exist nothing is changed.
"""

from __future__ import annotations

import ctypes

_BLAS_SET = (
    'scipy_openblas_set_num_threads64_',
    'scipy_openblas_set_num_threads',
    'openblas_set_num_threads64_',
    'openblas_set_num_threads',
)
_BLAS_GET = (
    'scipy_openblas_get_num_threads64_',
    'scipy_openblas_get_num_threads',
    'openblas_get_num_threads64_',
    'openblas_get_num_threads',
)


def openblas_libraries():
    """
    Return ``(library, setter, getter)`` of each OpenBLAS loaded in this process.

    Found through ``/proc/self/maps``; empty where that does not exist.
    """
    try:
        with open('/proc/self/maps') as fh:
            paths = sorted(
                {
                    line.split()[-1]
                    for line in fh
                    if 'openblas' in line.lower() and line.split()[-1].startswith('/')
                }
            )
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _BLAS_SET if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _BLAS_GET if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            out.append((lib, setter, getter))
    return out


class single_threaded_blas:
    """Context manager: OpenBLAS on one thread, the previous thread counts restored on exit."""

    def __enter__(self):
        self._saved = []
        for _lib, setter, getter in openblas_libraries():
            try:
                self._saved.append((setter, int(getter())))
                setter(ctypes.c_int(1))
            except Exception:  # an unexpected OpenBLAS build: leave it as it is
                pass
        return self

    def __exit__(self, *exc):
        for setter, n in self._saved:
            try:
                setter(ctypes.c_int(n))
            except Exception:
                pass
        return False


def one_blas_thread_for_good():
    """Put OpenBLAS on one thread for the rest of the process (a pool worker's initializer)."""
    single_threaded_blas().__enter__()
