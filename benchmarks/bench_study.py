#!/usr/bin/env python3
"""Throughput of a study: full-budget runs per hour of this machine for a thread layout.

A layout ``RxT`` runs R short FCDL loop runs side by side (separate processes, seeds 1..R),
each with T torch threads, and projects each run's full budget (1,000 warm-up loop steps,
15,100 CEM + update loop steps, 16 evaluations) from its measured per-phase times; runs per
hour = R x 3600 / (the slowest run's projected wall time). Measure on a quiet machine (the
reference kernel and the load average are recorded before and after)::

    python benchmarks/bench_study.py --layouts 1x2,2x1 --steps 200

Writes ``benchmarks/results/study.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from reference import reference, reference_units  # noqa: E402

FULL = {"init_steps": 1000, "train_steps": 15100, "evaluations": 16}
WARMUP = 25  # one random warm-up episode


def project(done: dict, steps: int) -> dict[str, float]:
    """Projected full-budget wall seconds of a short run (its ``done.json``)."""
    tm = done["timing_total_s"]
    total = WARMUP + steps
    env_s = tm["env"] / total
    loop_s = env_s + (tm["plan"] + tm["update"]) / steps
    eval_s = tm["eval"] + tm["checkpoint"]  # one evaluation, at the last step
    full = FULL["init_steps"] * env_s + FULL["train_steps"] * loop_s + FULL["evaluations"] * eval_s
    return {"loop_s_per_step": loop_s, "eval_s": eval_s, "projected_full_s": full}


def run_layout(runs: int, threads: int, steps: int, model: str) -> dict:
    """R runs x T threads side by side; their projections and the layout's runs per hour."""
    total = WARMUP + steps
    with tempfile.TemporaryDirectory() as tmp:
        procs = []
        t0 = time.perf_counter()
        for k in range(runs):
            cmd = [
                sys.executable, str(ROOT / "scripts" / "train.py"), "--model", model,
                "--seed", str(k + 1), "--steps", str(total), "--run-dir", f"{tmp}/r{k}",
                "--set", f"train.init_steps={WARMUP}", "--set", f"train.test_freq={total}",
                "--set", f"train.checkpoint_freq={total}", "--set", "train.progress=false",
                "--set", f"torch_threads={threads}",
            ]  # fmt: skip
            procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
        codes = [p.wait() for p in procs]
        wall = time.perf_counter() - t0
        if any(codes):
            raise RuntimeError(f"a run failed: exit codes {codes}")
        per_run = [
            project(json.loads((Path(tmp) / f"r{k}" / "done.json").read_text()), steps)
            for k in range(runs)
        ]
    slowest = max(r["projected_full_s"] for r in per_run)
    return {
        "runs": runs,
        "threads_per_run": threads,
        "steps_measured": steps,
        "wall_s": wall,
        "per_run": per_run,
        "projected_full_run_min": slowest / 60,
        "full_runs_per_hour": runs * 3600 / slowest,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--layouts", default="1x2,2x1", help="comma-separated RUNSxTHREADS")
    p.add_argument("--steps", type=int, default=200, help="CEM + update loop steps per run")
    p.add_argument("--model", default="fcdl")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "study.json"))
    args = p.parse_args(argv)
    result: dict = {
        "command": "python benchmarks/bench_study.py " + " ".join(argv or sys.argv[1:]),
        "model": args.model,
        "full_budget": FULL,
        "reference_before": reference(),
        "layouts": {},
    }
    for lay in [x for x in args.layouts.split(",") if x]:
        runs, threads = (int(v) for v in lay.split("x"))
        print(f"[{lay}] {runs} run(s) x {threads} thread(s), {args.steps} steps ...", flush=True)
        res = run_layout(runs, threads, args.steps, args.model)
        res["ref_units_per_loop_step"] = reference_units(
            max(r["loop_s_per_step"] for r in res["per_run"]), result["reference_before"]
        )
        result["layouts"][lay] = res
        print(json.dumps({lay: {k: v for k, v in res.items() if k != "per_run"}}), flush=True)
    result["reference_after"] = reference()
    result["load_avg_end"] = list(os.getloadavg())
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
