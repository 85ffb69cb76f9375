"""The compiled CPU path (numba, the optional ``ssdm[fast]`` extra): whether it is there, which backend a
call takes, and how many threads it uses. The max-mean DP (:mod:`ssdm_lightning.strategies.dp`), the band
maxima of the strategies and the pipeline's kernels (:mod:`ssdm_lightning.pipeline.kernels`) all ask here.

Backends: ``"torch"`` (vectorised torch, CPU or CUDA), ``"numba"`` (compiled CPU kernels; CUDA inputs are
copied to the CPU and back) and ``"auto"``: numba for CPU tensors when it is importable, else torch. The
max-mean DP alone also takes numba for CUDA inputs under ``"auto"`` (``auto_on_cuda``): its Dinkelbach
iterations are sequential per line, where a GPU gains nothing over the copy.

Threads: numba uses as many threads as torch (``torch.get_num_threads()``), so that ``OMP_NUM_THREADS`` or
``torch.set_num_threads`` bound both.
"""

from __future__ import annotations

import functools
from types import ModuleType

import torch

__all__ = ["BACKENDS", "numba_module", "numba_available", "check_backend", "use_numba", "follow_torch_threads"]

BACKENDS = ("auto", "torch", "numba")

NEEDS_NUMBA = "backend 'numba' needs numba (pip install 'ssdm[fast]'); use backend='torch'"


@functools.lru_cache(maxsize=1)
def numba_module() -> ModuleType | None:
    """The numba module, or None where it is not installed (imported on first use only)."""
    try:
        import numba
    except ImportError:
        return None
    return numba


def numba_available() -> bool:
    """Whether the compiled kernels can be used (numba importable)."""
    return numba_module() is not None


def check_backend(backend: str, what: str = "backend") -> str:
    """``backend`` if it is one of :data:`BACKENDS` and can run here; ``ValueError`` naming ``what`` otherwise."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown {what} {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "numba" and not numba_available():
        raise ValueError(NEEDS_NUMBA)
    return backend


def use_numba(device: torch.device, backend: str, auto_on_cuda: bool = False) -> bool:
    """Whether ``backend`` means the compiled kernels for a tensor on ``device`` (see the module docstring).

    Raises:
        ValueError: an unknown backend, or ``"numba"`` without numba (:func:`check_backend`), so that every
            compiled path refuses them alike.
    """
    if check_backend(backend) == "numba":
        return True
    return backend == "auto" and (auto_on_cuda or device.type == "cpu") and numba_available()


def follow_torch_threads() -> None:
    """Let numba use at most ``torch.get_num_threads()`` threads (a no-op without numba).

    Launching numba's OpenMP thread pool resets the process's OpenMP thread count, which torch reads as its
    own: torch's setting is put back after it."""
    numba = numba_module()
    if numba is None:
        return
    torch_threads = torch.get_num_threads()
    numba.set_num_threads(max(1, min(torch_threads, numba.config.NUMBA_NUM_THREADS)))
    if torch.get_num_threads() != torch_threads:
        torch.set_num_threads(torch_threads)
