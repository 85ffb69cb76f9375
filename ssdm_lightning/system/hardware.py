"""What the machine can do fast: the CPU's model and bf16 support, and a matmul rate to measure against.

bf16 autocast is several times faster than float32 on CPUs with native bf16 units (Intel AMX-BF16 or
AVX512-BF16, read from ``/proc/cpuinfo``'s flags) and on recent GPUs; elsewhere the CPU emulates it and
runs many times slower (about 40x on an AVX2 EPYC). :func:`bf16_warning` is the one line ``ssdm`` prints
for that case.

:func:`retain_freed_memory` keeps glibc from handing large freed blocks back to the kernel: a training step
allocates and frees the same few hundred MB every step, and fresh pages cost a page fault each.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import platform
import time
from pathlib import Path

import torch

__all__ = [
    "cpu_model",
    "cpu_flags",
    "cpu_has_native_bf16",
    "cpu_description",
    "matmul_rate",
    "bf16_warning",
    "retain_freed_memory",
    "freed_memory_retained",
    "BF16_FLAGS",
    "PRECISIONS",
    "tower_precision",
]

# CPU flags (Linux /proc/cpuinfo names) of native bf16 arithmetic
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@functools.lru_cache(maxsize=1)
def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ""


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` says."""
    for line in _cpuinfo().splitlines():
        if line.lower().startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """The first CPU's feature flags (empty where ``/proc/cpuinfo`` has none)."""
    for line in _cpuinfo().splitlines():
        if line.lower().startswith(("flags", "features")):
            return set(line.split(":", 1)[1].split())
    return set()


def cpu_has_native_bf16(flags: set[str] | None = None) -> bool | None:
    """Whether the CPU computes bf16 natively; None where its flags cannot be read (not Linux)."""
    flags = cpu_flags() if flags is None else flags
    if not flags:
        return None
    return any(flag in flags for flag in BF16_FLAGS)


def cpu_description() -> str:
    """``"<model>, <n> cores, bf16 flags: amx_bf16 avx512_bf16"`` (or ``none``), for benchmark headers."""
    flags = cpu_flags()
    native = [f for f in BF16_FLAGS if f in flags]
    simd = [f for f in ("avx2", "avx512f", "amx_tile") if f in flags]
    return (
        f"{cpu_model()}, {torch.get_num_threads()} torch threads, SIMD {' '.join(simd) or 'unknown'}, "
        f"bf16 flags: {' '.join(native) or 'none'}"
    )


def matmul_rate(dtype: torch.dtype = torch.float32, n: int = 2048, repeats: int = 5, device: str = "cpu") -> float:
    """GFLOP/s of an ``n x n`` matmul in ``dtype`` (best of ``repeats`` after a warm-up)."""
    a = torch.randn(n, n, device=device).to(dtype)
    b = torch.randn(n, n, device=device).to(dtype)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        if device != "cpu":
            torch.cuda.synchronize()
        start = time.perf_counter()
        a @ b
        if device != "cpu":
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - start)
    return 2 * n**3 / best / 1e9


def bf16_warning(precision: str | int | None, accelerator: str) -> str | None:
    """The warning line for a bf16 run on a CPU without native bf16, else None.

    Args:
        precision: Lightning's ``trainer.precision`` (``"bf16-mixed"``, ``"bf16-true"``, ``32``...).
        accelerator: ``"cpu"`` or another accelerator's name (only the CPU is checked).
    """
    if "bf16" not in str(precision) or accelerator != "cpu" or cpu_has_native_bf16() is not False:
        return None
    return (
        f"[ssdm] warning: --trainer.precision {precision} on a CPU without native bf16 ({cpu_model()}: none of "
        f"{', '.join(BF16_FLAGS)} in its flags) runs many times slower than float32; use --trainer.precision 32"
    )


# inference precisions of the towers (``disparity(precision=...)``, ``ssdm predict --precision``)
PRECISIONS = ("32", "bf16", "auto")


def tower_precision(
    precision: str, device: torch.device | str = "cpu", flags: set[str] | None = None
) -> tuple[torch.dtype | None, str | None]:
    """The autocast dtype of a metric's towers at inference, and the line to print about the choice.

    ``"32"``: float32 (None). ``"bf16"``: bf16 autocast, as asked, with a warning line on a CPU without
    native bf16 (about 40x slower than float32 on an AVX2 EPYC). ``"auto"``: bf16 where it pays, on a CPU whose flags name one of
    :data:`BF16_FLAGS` or a CUDA device that supports bf16, else float32 with one line saying why. The
    similarities themselves are always computed in float32 from the descriptors (:mod:`zoo.similarity`).

    Args:
        precision: one of :data:`PRECISIONS`.
        device: where the towers run.
        flags: the CPU's flags (tests); None reads ``/proc/cpuinfo``.

    Returns:
        ``(dtype, line)``: ``torch.bfloat16`` or None (float32), and a line to print or None.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"unknown precision {precision!r}; valid: {', '.join(PRECISIONS)}")
    device = torch.device(device)
    if precision == "32":
        return None, None
    if device.type == "cuda":
        native = torch.cuda.is_bf16_supported()
        if precision == "bf16" or native:
            return torch.bfloat16, None
        return None, f"[ssdm] precision auto: float32 ({torch.cuda.get_device_name(device)} has no bf16 support)"
    if device.type != "cpu":
        return (torch.bfloat16, None) if precision == "bf16" else (None, None)
    native = cpu_has_native_bf16(cpu_flags() if flags is None else flags)
    if precision == "bf16":
        slow = (
            f"[ssdm] warning: precision bf16 on a CPU without native bf16 ({cpu_model()}: none of "
            f"{', '.join(BF16_FLAGS)} in its flags) runs many times slower than float32; use precision 32 or auto"
        )
        return torch.bfloat16, slow if native is False else None
    if native:
        return torch.bfloat16, None
    why = "its flags cannot be read" if native is None else f"none of {', '.join(BF16_FLAGS)} in its flags"
    return None, f"[ssdm] precision auto: float32, the CPU ({cpu_model()}) has no native bf16 ({why})"


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX = -1, -4


@functools.lru_cache(maxsize=1)
def retain_freed_memory(trim_threshold: int = 1 << 30) -> bool:
    """Keep freed memory in this process for its next allocations (glibc only); True where it took effect.

    By default glibc serves every block over 32 MB with its own ``mmap`` and unmaps it on free, so each
    training step's large tensors (cost volumes, the tower's activations and their gradients) come back as
    fresh pages, each zeroed by the kernel on first touch. With ``mmap`` off for malloc (``M_MMAP_MAX`` 0)
    and the heap trimmed only past ``trim_threshold`` bytes free, the next step reuses the same pages.
    Measured with ``benchmarks/bench_train.py`` (AMD EPYC, 2 cores, float32, Middlebury preset, k = 4,
    2026-12-19): a step 1.67 -> 1.41 s. The price: a process's resident memory stays near its peak after a
    large allocation is freed. A no-op (False) on other C libraries (macOS, Windows, musl).
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)))
    except (OSError, AttributeError):
        return False


def freed_memory_retained() -> bool:
    """Whether :func:`retain_freed_memory` took effect in this process (without calling it for the first
    time): its heap then keeps freed blocks, and a sequence of large tensors of several sizes can need more
    than their sum (see :func:`ssdm_lightning.inference.peak_volume_factor`)."""
    return retain_freed_memory.cache_info().currsize > 0 and retain_freed_memory()
