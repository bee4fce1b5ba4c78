"""Thread limits: one BLAS thread for numerics that must not depend on the thread count, and one
compute thread (torch's and BLAS's) for timings.

numpy's matrix products run in the BLAS library (OpenBLAS in the numpy wheels), one thread per
core by default, and the last bits of a product can depend on how many threads share it.
:func:`one_blas_thread` pins it to one thread for a block (cheaply: the controller is found
once). ``torch.set_num_threads(1)`` leaves BLAS alone, so a figure measured "on one thread" has
to limit both (:func:`one_thread`).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread", "one_thread", "one_torch_thread"]


_CACHE: dict[int, ThreadpoolController] = {}


def _controller() -> ThreadpoolController:
    """The thread pools of the libraries loaded so far, found again whenever modules were
    imported since (a module may bring another BLAS library)."""
    key = len(sys.modules)
    found = _CACHE.get(key)
    if found is None:
        _CACHE.clear()
        found = _CACHE[key] = ThreadpoolController()
    return found


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with the BLAS library on one thread; restored afterwards. When every BLAS
    pool already has one thread (inside :func:`one_thread`, or with ``OMP_NUM_THREADS=1``) the
    block runs as it is, without threadpoolctl's limiter (which queries every library)."""
    ctl = _controller()
    if all(lib.get_num_threads() == 1 for lib in ctl.lib_controllers if lib.user_api == "blas"):
        yield
        return
    with ctl.limit(limits=1, user_api="blas"):
        yield


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch thread (restored afterwards). For short elementwise work in a
    loop: on a busy machine torch's thread pool waits for a core it shares with other work, and
    a 1 ms copy then takes several. Elementwise results do not depend on the thread count."""
    import torch

    old = torch.get_num_threads()
    if old == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


@contextmanager
def one_thread() -> Iterator[None]:
    """Run the block on one torch thread and one BLAS thread; both are restored afterwards."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with one_blas_thread():
            yield
    finally:
        torch.set_num_threads(old)
