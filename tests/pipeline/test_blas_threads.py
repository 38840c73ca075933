"""One BLAS thread while a frame is processed, and the BLAS threads as they were after."""

from __future__ import annotations

import numpy as np
from threadpoolctl import threadpool_info

from reefmap.pipeline.blas_threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_blas_runs_on_one_thread_inside_and_as_before_after():
    before = _blas_threads()
    assert before, "NumPy's BLAS is loaded"
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
        # the products are the same on one thread
        rng = np.random.default_rng(0)
        a, b = rng.random((41, 4)), rng.random((4, 20000))
        inside = a @ b
    assert _blas_threads() == before
    np.testing.assert_array_equal(inside, a @ b)
