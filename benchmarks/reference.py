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
    python benchmarks/reference.py --per-core   # also one-thread GFLOP/s pinned to each core
    python benchmarks/reference.py --per-core --repeat 5 --out FILE   # five readings, to a file

On a shared host the cores need not run at one speed: a neighbour on the physical core behind
one virtual CPU slows only that one, and a one-thread run placed there by the scheduler is
slower for no reason in its own code. ``--per-core`` shows it (Linux only).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "ros_ws" / "src" / "fcdl_model") not in sys.path:
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "fcdl_model"))

from fcdl_model.runtime import reference_gflops  # noqa: E402


def per_core_gflops(reps: int = 40) -> dict[int, float]:
    """One-thread GFLOP/s of the reference kernel with this thread pinned to each core in turn
    (``os.sched_setaffinity``; the affinity is restored afterwards)."""
    cores = sorted(os.sched_getaffinity(0))
    out: dict[int, float] = {}
    try:
        for core in cores:
            os.sched_setaffinity(0, {core})
            out[core] = round(reference_gflops(1, reps), 2)
    finally:
        os.sched_setaffinity(0, cores)
    return out


def reference() -> dict[str, Any]:
    """The reference kernel's GFLOP/s at 1 and 2 threads, with the load and the machine."""
    import torch

    return {
        "kernel": "bmm float32 [10, 256, 128] @ [10, 128, 128]",
        "gflops_1thread": round(reference_gflops(1), 2),
        "gflops_2threads": round(reference_gflops(2), 2),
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
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--per-core", action="store_true", help="also the one-thread GFLOP/s on each core"
    )
    parser.add_argument("--repeat", type=int, default=1, help="readings, one after the other")
    parser.add_argument("--out", type=Path, help="write the readings (a JSON list) here")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    readings = []
    for _ in range(args.repeat):
        result = reference()
        if args.per_core:
            result["gflops_1thread_per_core"] = per_core_gflops()
        readings.append(result)
    text = json.dumps(readings if args.repeat > 1 or args.out else readings[0], indent=1)
    if args.out:
        args.out.write_text(text + "\n")
    print(text)
