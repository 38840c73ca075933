"""One BLAS thread while a frame is processed.

A frame's work is the compiled kernels (numba's threads) and the network (ONNX Runtime's); NumPy's BLAS only
sees small products there. OpenBLAS's threads spin for a while after each call it parallelises, on the same
cores: on 2 cores that slowed the next kernels and the next inference by up to twice (docs/performance.md).
The products give the same bits on one thread (each output element is one thread's dot product either way).
"""

from __future__ import annotations

from contextlib import AbstractContextManager
from functools import cache

from threadpoolctl import ThreadpoolController

__all__ = ["one_blas_thread"]


@cache
def _controller() -> ThreadpoolController:
    return ThreadpoolController()


def one_blas_thread() -> AbstractContextManager:
    """A context in which the BLAS libraries loaded when first called run on one thread (restored after)."""
    return _controller().limit(limits=1, user_api="blas")
