#!/usr/bin/env python3
"""What batching S seeds in one process could gain at most (issue 17, item 1).

S seeds trained side by side with stacked parameters do at least the work of one model on
an S-times larger batch: the same FLOPs, no larger matmuls (S x N head matmuls of B rows
instead of N of S x B rows) and S times the optimizer's parameters. So the time of one
model's update on S x 256 sequences, and of one roll-out of S x 640 candidates, is a floor
under the stacked step, and ``S * t(1) / t(S)`` bounds the speed-up of a stacked study
(runs per hour) from above. This measures that bound for the default Chemical models at one
thread, and writes it to ``benchmarks/results/seed_stack.json``:

    nice -n 10 .venv/bin/python benchmarks/bench_seed_stack.py --stack 1,2,5
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
for _pkg in ("fcdl_sim", "fcdl_model"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / _pkg))

import torch  # noqa: E402
import torch.nn.functional as Fn  # noqa: E402
from bench_models import _one_hot, _time, random_batch  # noqa: E402
from fcdl_model import build_model  # noqa: E402
from fcdl_sim.chemical import chemical_spec  # noqa: E402


def stacked_times(name: str, stack: int, reps: int, seed: int = 0) -> dict:
    """One model's update on ``stack`` x 256 sequences and roll-out of ``stack`` x 640
    candidates (random clean one-hot inputs, roll-out memo off: the computation itself)."""
    gen = torch.Generator().manual_seed(seed)
    model = build_model(name, chemical_spec(), seed=seed)
    model.rollout_memo = None
    B, H = 256 * stack, 3
    batch = random_batch(gen, B, H)
    opt = model.make_optimizer()
    update = _time(lambda: model.train_step(batch, opt), reps=reps, warmup=1)
    starts = _one_hot(torch.randint(0, 5, (10 * stack, 10), generator=gen), 5)
    starts = starts.repeat_interleave(64, 0)
    acts = Fn.one_hot(torch.randint(0, 50, (640 * stack, H), generator=gen), 50).float()
    model.eval()
    rollout = _time(lambda: model.rollout(starts, acts), reps=3 * reps, warmup=1)
    return {"update": update, "rollout_640x3": rollout}


def bounds(times: dict[str, dict]) -> dict[str, dict[str, float]]:
    """``S * t(1) / t(S)`` per stack size from the minimum wall times: the most a stacked
    update / roll-out could gain over S separate runs."""
    one = times["1"]
    return {
        s: {
            part: round(int(s) * one[part]["min_ms"] / t[part]["min_ms"], 2)
            for part in ("update", "rollout_640x3")
        }
        for s, t in times.items()
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="fcdl,ncd,mlp")
    ap.add_argument("--stack", default="1,2,5", help="comma-separated S (must include 1)")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "seed_stack.json"))
    args = ap.parse_args()
    stacks = [int(s) for s in args.stack.split(",")]
    if 1 not in stacks:
        ap.error("--stack must include 1 (the unstacked baseline)")
    from fcdl_model.runtime import keep_freed_memory
    from reference import reference

    keep_freed_memory()
    torch.set_num_threads(args.threads)
    ref_before, load_before = reference(), [round(x, 2) for x in os.getloadavg()]
    results = {}
    for name in args.models.split(","):
        times = {str(s): stacked_times(name, s, args.reps) for s in stacks}
        results[name] = {"times": times, "bound": bounds(times)}
        for s, b in results[name]["bound"].items():
            t = times[s]
            print(
                f"{name:6s} S={s}: update {t['update']['min_ms']:8.1f} ms, roll-out "
                f"{t['rollout_640x3']['min_ms']:7.1f} ms (min wall); bound on the stacked "
                f"speed-up: update {b['update']:.2f}x, roll-out {b['rollout_640x3']:.2f}x",
                flush=True,
            )
    out = {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "torch": torch.__version__,
        "threads": args.threads,
        "cpu_count": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "loadavg": {"before": load_before, "after": [round(x, 2) for x in os.getloadavg()]},
        "workload": {
            "update": "train_step on S x 256 sequences x 3 steps (one model)",
            "rollout_640x3": "rollout() of S x 640 candidates, H = 3, eval mode, memo off",
            "bound": "S * t(1) / t(S) from minimum wall times: the most S stacked seeds "
            "could gain over S separate runs",
        },
        "reference_before": ref_before,
        "reference_after": reference(),
        "results": results,
    }
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
