"""One compute thread for timings: torch's intra-op pool and the BLAS library under numpy.

``torch.set_num_threads(1)`` leaves numpy's BLAS (OpenBLAS in the numpy wheels) at its own
default, one thread per core, and the contracts' runtime forward is numpy matrix products, so a
figure measured "on one thread" has to limit both.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from threadpoolctl import threadpool_limits

__all__ = ["one_thread"]


@contextmanager
def one_thread() -> Iterator[None]:
    """Run the block on one torch thread and one BLAS thread; both are restored afterwards."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            yield
    finally:
        torch.set_num_threads(old)
