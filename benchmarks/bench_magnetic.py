"""Magnetic env speed and dynamics checks -> benchmarks/results/magnetic.json.

Measures, through the Gymnasium env (what callers see), the wall-clock time of ``step`` and
``reset`` for the robosuite backend (sim dt 0.005, the default; and dt 0.002, robosuite's own
default, for reference) and the raw-MuJoCo backend. Also records the dynamics checks that
justify the defaults: the ball/end-effector deviation between sim dt 0.002 and 0.005, the
ball agreement between the two backends, and how well the one-step ball displacement is
explained by the current positions (the position-only state is Markov when R^2 ~ 1).

Usage: ``python benchmarks/bench_magnetic.py [--episodes N] [--out PATH]`` (about a minute on
2 shared cores with the defaults; run it with ``nice -n 10``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "fcdl_sim"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from fcdl_sim.magnetic import RED, MagneticEnv, scene  # noqa: E402
from reference import reference  # noqa: E402


def _layout_opts(rng: np.random.Generator) -> dict:
    """A magnetic layout (both red) with the ball and box apart on the table."""
    lay = None
    while lay is None or np.hypot(*np.subtract(lay[0], lay[1])) < 0.15:
        lay = (tuple(rng.uniform(-0.2, 0.2, 2)), tuple(rng.uniform(-0.2, 0.2, 2)))
    return {"layout": {"ball_color": RED, "ball_pos": lay[0], "box_color": RED, "box_pos": lay[1]}}


def time_env(env: MagneticEnv, episodes: int, seed: int) -> dict:
    """Median/mean wall ms and median CPU ms of reset and step over ``episodes``
    random-action episodes (CPU time is what a call costs; wall time also shows the machine's
    load, the cores being shared)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)  # warm-up (numba, caches)
    for _ in range(env.horizon):
        env.step(rng.uniform(-1, 1, 3))
    resets, steps, resets_cpu, steps_cpu = [], [], [], []
    for ep in range(episodes):
        t0, c0 = time.perf_counter(), time.process_time()
        env.reset(seed=seed + 1 + ep)
        resets.append(time.perf_counter() - t0)
        resets_cpu.append(time.process_time() - c0)
        for _ in range(env.horizon):
            a = rng.uniform(-1, 1, 3)
            t0, c0 = time.perf_counter(), time.process_time()
            env.step(a)
            steps.append(time.perf_counter() - t0)
            steps_cpu.append(time.process_time() - c0)
    return {
        "step_ms_median": 1e3 * float(np.median(steps)),
        "step_ms_mean": 1e3 * float(np.mean(steps)),
        "step_cpu_ms_median": 1e3 * float(np.median(steps_cpu)),
        "reset_ms_median": 1e3 * float(np.median(resets)),
        "reset_ms_mean": 1e3 * float(np.mean(resets)),
        "reset_cpu_ms_median": 1e3 * float(np.median(resets_cpu)),
        "episodes": episodes,
    }


def rollouts(env: MagneticEnv, seeds: list[int], actions: np.ndarray, magnetic: bool) -> list:
    """States [T+1, 11] and applied forces [T, 2] for each seed (magnetic layouts if asked)."""
    out = []
    for s in seeds:
        opts = _layout_opts(np.random.default_rng(s)) if magnetic else None
        obs, _ = env.reset(seed=s, options=opts)
        states, forces = [obs["state"].astype(np.float64)], []
        for a in actions:
            obs, _, _, _, info = env.step(a)
            states.append(obs["state"].astype(np.float64))
            forces.append(info["magnetic_force"])
        out.append((np.array(states), np.array(forces)))
    return out


def markov_r2(runs: list) -> float:
    """R^2 of the one-step ball displacement regressed on the applied force (no intercept)
    over steps where the ball is not touching the box."""
    disp, force = [], []
    for states, forces in runs:
        d = np.diff(states[:, 2:4], axis=0)
        gap = np.linalg.norm(states[:-1, 2:4] - states[:-1, 6:8], axis=1)
        keep = gap > scene.BALL_RADIUS + scene.BOX_HALF_SIZE * np.sqrt(2) + 0.01
        disp.append(d[keep])
        force.append(forces[keep])
    d, f = np.concatenate(disp), np.concatenate(force)
    coef, *_ = np.linalg.lstsq(f, d, rcond=None)
    resid = d - f @ coef
    return float(1.0 - (resid**2).sum() / ((d - d.mean(0)) ** 2).sum())


def main() -> None:
    """Run the benchmark and write the JSON results file."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "magnetic.json")
    args = p.parse_args()

    load_before = os.getloadavg()[0]
    ref_before = reference()
    t0 = time.perf_counter()
    rs = MagneticEnv(backend="robosuite")
    construct_rs = time.perf_counter() - t0
    t0 = time.perf_counter()
    mj = MagneticEnv(backend="mujoco")
    construct_mj = time.perf_counter() - t0
    rs002 = MagneticEnv(backend="robosuite", sim_timestep=0.002)

    speed = {
        "robosuite": {**time_env(rs, args.episodes, 100), "construct_s": construct_rs},
        "mujoco": {**time_env(mj, args.episodes, 100), "construct_s": construct_mj},
        "robosuite_dt0.002": time_env(rs002, max(4, args.episodes // 4), 100),
    }

    actions = np.random.default_rng(7).uniform(-1, 1, (scene.HORIZON, 3))
    seeds = list(range(200, 208))
    runs_rs = rollouts(rs, seeds, actions, magnetic=True)
    runs_mj = rollouts(mj, seeds, actions, magnetic=True)
    runs_002 = rollouts(rs002, seeds, actions, magnetic=True)
    runs_free = rollouts(rs, seeds, actions, magnetic=False)
    ball_travel = [float(np.linalg.norm(s[-1, 2:4] - s[0, 2:4])) for s, _ in runs_rs]
    non_mag = [
        float(np.abs(s[:, 2:4] - s[0, 2:4]).max())
        for s, _ in runs_free
        if not (s[0, 0] == 1.0 and s[0, 4] == 1.0)
    ]
    checks = {
        "backend_ball_max_dev_m": max(
            float(np.abs(a[:, 2:4] - b[:, 2:4]).max()) for (a, _), (b, _) in zip(runs_rs, runs_mj)
        ),
        "backend_ee_max_dev_m": max(
            float(np.abs(a[:, 8:11] - b[:, 8:11]).max())
            for (a, _), (b, _) in zip(runs_rs, runs_mj)
        ),
        "dt0.002_vs_dt0.005_ball_max_dev_m": max(
            float(np.abs(a[:, 2:4] - b[:, 2:4]).max()) for (a, _), (b, _) in zip(runs_rs, runs_002)
        ),
        "dt0.002_vs_dt0.005_ee_max_dev_m": max(
            float(np.abs(a[:, 8:11] - b[:, 8:11]).max())
            for (a, _), (b, _) in zip(runs_rs, runs_002)
        ),
        "magnetic_ball_travel_per_episode_m_mean": float(np.mean(ball_travel)),
        "non_magnetic_ball_max_motion_m": max(non_mag) if non_mag else None,
        "ball_step_vs_force_r2_robosuite": markov_r2(runs_rs),
        "ball_step_vs_force_r2_dt0.002": markov_r2(runs_002),
        "episodes_per_check": len(seeds),
    }
    import mujoco
    import robosuite

    result = {
        "reference_before": ref_before,
        "reference_after": reference(),
        "speed": speed,
        "checks": checks,
        "config": {
            "control_freq_hz": scene.DEFAULT_CONTROL_FREQ,
            "sim_timestep_s": scene.DEFAULT_SIM_TIMESTEP,
            "horizon": scene.HORIZON,
            "hard_reset": False,
        },
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "robosuite": robosuite.__version__,
            "mujoco": mujoco.__version__,
            # shared machine: timings are only comparable at a low load average
            "load_avg_1min_before": load_before,
            "load_avg_1min_after": os.getloadavg()[0],
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
