#!/usr/bin/env python3
"""Runs per hour of a sweep on this machine: the local backend (one process, and two fresh
processes side by side) and Ray (a local Ray started for the sweep, 2 workers x 1 torch
thread), on the same tiny sweep (2 methods x 2 seeds, 50 loop steps, small models). Ray's wall
time includes starting and stopping its local cluster; so the numbers show its overhead.

Writes ``benchmarks/results/sweep.json`` (with the load average before and after each part:
the machine is shared, so wall times move with the load).

    nice -n 5 .venv/bin/python benchmarks/bench_sweep.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import secrets
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

from fcdl_planner.config import load_config  # noqa: E402
from fcdl_planner.records import load_records  # noqa: E402
from fcdl_planner.sweep import execute  # noqa: E402

TINY = [
    "model.config={feature_dim: 16, head_dims: [16, 16]}",
    "model.batch_size=16",
    "env.num_envs=2",
    "env.num_test_envs=2",
    "env.test_tasks=[test1]",
    "train.total_steps=50",
    "train.init_steps=25",
    "train.test_freq=50",
    "train.checkpoint_freq=25",
    "train.eval_batch_size=16",
    "train.ood_batch_size=32",
    "cem.num_candidates=8",
    "cem.num_elites=4",
    "cem.num_iters=1",
    "torch_threads=1",
]


def jobs(root: Path, methods: list[str], seeds: list[int]) -> list:
    """The sweep's ``(label, cfg, out, method)`` jobs under ``root``."""
    out = []
    for seed in seeds:
        for m in methods:
            cfg = load_config(None, [*TINY, f"model.name={m}", f"seed={seed}"])
            out.append((f"{m} s{seed}", cfg, root / m / f"s{seed}", m))
    return out


def measure(backend: str, workers: int, methods: list[str], seeds: list[int]) -> dict:
    """Wall time of one fresh sweep on ``backend`` with ``workers`` side by side."""
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        todo = jobs(root, methods, seeds)
        load0 = os.getloadavg()
        t0 = time.perf_counter()
        outcomes = execute(todo, backend, workers, 0, root / "records", report=lambda s: None)
        wall = time.perf_counter() - t0
        load1 = os.getloadavg()
        bad = [o for o in outcomes if o.status != "done"]
        if bad:
            raise RuntimeError(f"{backend}: {bad}")
        run_wall = [r["wall_s"] for r in load_records(root / "records")]
    return {
        "backend": backend,
        "workers": workers,
        "torch_threads": 1,
        "runs": len(todo),
        "wall_s": round(wall, 2),
        "runs_per_hour": round(3600 * len(todo) / wall, 1),
        "mean_run_loop_wall_s": round(sum(run_wall) / len(run_wall), 2),
        "load_avg_before": [round(x, 2) for x in load0],
        "load_avg_after": [round(x, 2) for x in load1],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--methods", default="fcdl,ncd")
    p.add_argument("--seeds", default="1,2")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "sweep.json"))
    args = p.parse_args(argv)
    methods = args.methods.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    # a throwaway token for the local Ray (Ray would otherwise write one to ~/.ray)
    os.environ.setdefault("RAY_AUTH_TOKEN", secrets.token_hex(32))
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    results = []
    for backend, workers in (("local", 1), ("local", 2), ("ray", 2)):
        results.append(measure(backend, workers, methods, seeds))
        print(json.dumps(results[-1]), flush=True)
    import ray

    doc = {
        "what": "runs per hour of a tiny sweep (2 methods x 2 seeds, 50 loop steps, "
        "25 warm-up, small models); Ray wall includes starting its local cluster",
        "methods": methods,
        "seeds": seeds,
        "config": TINY,
        "machine": {"platform": platform.platform(), "cores": os.cpu_count()},
        "ray": ray.__version__,
        "results": results,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
