"""A fixed reference kernel measured beside every benchmark, so that its times can be compared
across machines and machine states.

The kernel is the shape that dominates the models' cost: a batched matmul ``[10, 256, 128] @
[10, 128, 128]`` (ten heads' generative layer on a 256-row batch), float32, timed at one and at
two torch threads (median of repeated calls). A benchmark records :func:`reference` before and
after its own measurements together with the load average; ``docs/results.md`` quotes
*reference units*: a time multiplied by the one-thread reference GFLOP/s, i.e. how many GFLOP
the reference kernel does in that time — the same number on a machine twice as fast, or on this
one when a neighbour halves its share of the core.

    python benchmarks/reference.py          # prints the kernel's GFLOP/s here and now
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from typing import Any

SHAPE = (10, 256, 128, 128)  # batch, rows, inner, cols


def kernel_gflops(threads: int, reps: int = 40) -> float:
    """Median GFLOP/s of the reference batched matmul at ``threads`` torch threads."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        b, n, k, m = SHAPE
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


def reference() -> dict[str, Any]:
    """The reference kernel's GFLOP/s at 1 and 2 threads, with the load and the machine."""
    import torch

    return {
        "kernel": "bmm float32 [10, 256, 128] @ [10, 128, 128]",
        "gflops_1thread": round(kernel_gflops(1), 2),
        "gflops_2threads": round(kernel_gflops(2), 2),
        "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "torch": torch.__version__,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def reference_units(seconds: float, ref: dict[str, Any]) -> float:
    """``seconds`` in reference units (GFLOP of the one-thread reference kernel)."""
    return seconds * float(ref["gflops_1thread"])


if __name__ == "__main__":
    print(json.dumps(reference(), indent=1))
