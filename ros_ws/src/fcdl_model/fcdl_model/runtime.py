"""Process-level settings for fast CPU inference and training.

glibc serves allocations above its mmap threshold (128 KiB, raised only as large chunks are
freed) with fresh pages from the kernel, so every new ``[10, 640, 128]`` activation of a
forward pass pays page faults; on this project's models that is ~35% of a 640-row
prediction in a fresh process. :func:`keep_freed_memory` keeps large blocks in the heap
instead (the memory is reused by the next call and not returned to the system).

:func:`reference_gflops` times a fixed kernel, so that a wall time can be read against how
fast the host was at the time (benchmarks and run records keep it beside their times).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import statistics
import sys
import time

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_LIMIT = 1 << 30  # blocks up to 1 GiB come from the heap; free memory is kept up to 1 GiB
_done = False


def keep_freed_memory() -> bool:
    """Raise glibc's mmap and trim thresholds for this process (idempotent).

    Returns whether the setting is active (False off Linux/glibc, where it is a no-op).
    """
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, _LIMIT) == 1
        ok = ok and libc.mallopt(_M_TRIM_THRESHOLD, _LIMIT) == 1
    except (OSError, AttributeError):  # not glibc (musl, macOS)
        return False
    _done = ok
    return ok


def thread_layout(requested: int) -> str:
    """One line saying how many torch threads this process uses, of how many cores, and the
    machine's load (what ``train``, ``train_offline`` and ``reproduce`` print at start)."""
    import torch

    cores = os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    used = torch.get_num_threads()
    how = "torch default" if not requested else "torch_threads"
    return (
        f"[threads] torch {used} ({how}), interop {torch.get_num_interop_threads()}; "
        f"{cores} cores, load {load:.2f}"
        + (
            "; more threads than idle cores: expect slow-down"
            if used > max(cores - load, 1)
            else ""
        )
    )


REFERENCE_SHAPE = (10, 256, 128, 128)  # batch, rows, inner, cols


def reference_gflops(threads: int = 1, reps: int = 40) -> float:
    """Median GFLOP/s of the reference kernel at ``threads`` torch threads: a float32 batched
    matmul ``[10, 256, 128] @ [10, 128, 128]`` (ten heads' generative layer on a 256-row
    batch, the shape that dominates the models' cost). Uses its own generator; the thread
    count is restored afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        b, n, k, m = REFERENCE_SHAPE
        gen = torch.Generator().manual_seed(0)
        x = torch.randn(b, n, k, generator=gen)
        w = torch.randn(b, k, m, generator=gen)
        out = torch.empty(b, n, m)
        for _ in range(5):
            torch.bmm(x, w, out=out)
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            torch.bmm(x, w, out=out)
            times.append(time.perf_counter() - t0)
        return 2.0 * b * n * k * m / statistics.median(times) / 1e9
    finally:
        torch.set_num_threads(before)
