#!/usr/bin/env python3
"""Speed of the Chemical environment (vectorised path), written to a results file.

Measures transitions/s of ``ChemicalVecEnv.step`` for 1, 10, 100 and 1000 envs (train/fork:
clean observations; test3/chain: 6 noisy nodes), the same including a reset every 25 steps,
one Gymnasium env made with ``gymnasium.make`` for reference, and the stateless
``step_colors`` (sample and argmax) on a planner-sized batch. Takes well under a minute.

    nice -n 10 .venv/bin/python benchmarks/bench_chemical_env.py
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "fcdl_sim"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import fcdl_sim  # noqa: E402, F401
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from fcdl_sim.chemical import ChemicalVecEnv, Mechanisms, step_colors  # noqa: E402
from reference import reference  # noqa: E402

NUM_ENVS = (1, 10, 100, 1000)
CONFIGS = (("full_fork", "train"), ("full_chain", "test3"))


WINDOWS = 3


def _rate(unit, seconds: float, untimed=None) -> tuple[float, float]:
    """Transitions/s of ``unit() -> transitions`` by wall clock and by process CPU time: the
    best of ``WINDOWS`` windows of ``seconds / WINDOWS`` each (the best window is the least
    disturbed by other jobs on a shared machine; CPU time is less sensitive to them).
    ``untimed()`` runs after every unit, outside the clocks."""
    best_wall = best_cpu = 0.0
    for _ in range(WINDOWS):
        n, wall, cpu, start = 0, 0.0, 0.0, time.perf_counter()
        while time.perf_counter() - start < seconds / WINDOWS:
            w0, c0 = time.perf_counter(), time.process_time()
            n += unit()
            wall += time.perf_counter() - w0
            cpu += time.process_time() - c0
            if untimed is not None:
                untimed()
        best_wall = max(best_wall, n / wall)
        best_cpu = max(best_cpu, n / max(cpu, 1e-9))
    return round(best_wall, 1), round(best_cpu, 1)


def bench_vec(mech: Mechanisms, rule: str, task: str, e: int, seconds: float) -> dict:
    env = ChemicalVecEnv(e, rule=rule, task=task, mechanisms=mech)
    env.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 50, (25, e))

    def steps() -> int:  # 24 timed steps; the 25th and the reset are untimed
        for t in range(24):
            env.step(actions[t])
        return 24 * e

    def finish() -> None:
        env.step(actions[24])
        env.reset()

    def episode() -> int:
        env.reset()
        for t in range(25):
            env.step(actions[t])
        return 25 * e

    step_wall, step_cpu = _rate(steps, seconds, finish)
    ep_wall, ep_cpu = _rate(episode, seconds)
    return {
        "num_envs": e,
        "rule": rule,
        "task": task,
        "step_transitions_per_s": step_wall,
        "step_transitions_per_cpu_s": step_cpu,
        "with_reset_transitions_per_s": ep_wall,
        "with_reset_transitions_per_cpu_s": ep_cpu,
    }


def bench_gym(mech: Mechanisms, seconds: float) -> dict:
    env = gym.make("fcdl_sim/Chemical-v0", rule="full_fork", task="train", mechanisms=mech)
    env.reset(seed=0)

    def episode() -> int:
        env.reset()
        for t in range(25):
            env.step((7 * t) % 50)
        return 25

    wall, cpu = _rate(episode, seconds)
    return {
        "rule": "full_fork",
        "task": "train",
        "with_reset_transitions_per_s": wall,
        "with_reset_transitions_per_cpu_s": cpu,
    }


def bench_step_colors(mech: Mechanisms, batch: int, seconds: float) -> dict:
    rng = np.random.default_rng(0)
    colors = rng.integers(0, 5, (batch, 10))
    colors[: batch // 5, 0] = 0
    actions = rng.integers(0, 50, batch)
    out: dict = {"batch": batch, "rule": "full_chain"}
    for mode in ("sample", "argmax"):
        gen = rng if mode == "sample" else None

        def call(mode: str = mode, gen: np.random.Generator | None = gen) -> int:
            step_colors(colors, actions, mech, "full_chain", gen, mode=mode)
            return batch

        wall, cpu = _rate(call, seconds)
        out[f"{mode}_transitions_per_s"] = wall
        out[f"{mode}_transitions_per_cpu_s"] = cpu
    return out


def machine_info() -> dict:
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except OSError:
        commit = ""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "git_commit": commit,
        "note": "shared 2-core dev machine; other jobs may run concurrently",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=1.0, help="time per measurement")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "chemical_env.json"
    )
    args = parser.parse_args()
    mech = Mechanisms.from_seed(0)
    load_before = os.getloadavg()[0]
    ref_before = reference()
    started = time.perf_counter()
    vec = []
    for rule, task in CONFIGS:
        for e in NUM_ENVS:
            row = bench_vec(mech, rule, task, e, args.seconds)
            vec.append(row)
            print(json.dumps(row))
    single = bench_gym(mech, args.seconds)
    print(json.dumps(single))
    sc = bench_step_colors(mech, 640, args.seconds)
    print(json.dumps(sc))
    result = {
        "benchmark": "chemical_env",
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": machine_info(),
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},
        "seconds_per_measurement": args.seconds,
        "statistic": f"best of {WINDOWS} equal windows per measurement",
        "vectorised": vec,
        "gym_make_single_env": single,
        "step_colors": sc,
        "wall_s": round(time.perf_counter() - started, 1),
        "reference_before": ref_before,
        "reference_after": reference(),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out} in {result['wall_s']} s")


if __name__ == "__main__":
    main()
