"""one_thread limits both torch's pool and numpy's BLAS, and restores them."""

from __future__ import annotations

import torch
from threadpoolctl import threadpool_info

from percorr.util.threads import one_thread


def _blas_threads() -> list[int]:
    return [int(p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"]


def test_one_thread_limits_torch_and_blas_and_restores() -> None:
    torch_before, blas_before = torch.get_num_threads(), _blas_threads()
    assert blas_before, "numpy should load a BLAS library"
    with one_thread():
        assert torch.get_num_threads() == 1
        assert set(_blas_threads()) == {1}
    assert torch.get_num_threads() == torch_before
    assert _blas_threads() == blas_before
