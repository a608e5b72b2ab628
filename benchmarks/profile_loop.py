#!/usr/bin/env python3
"""Where the loop's time goes: torch.profiler's top operators of one FCDL update and of one
10-env CEM call (default sizes, one torch thread), written to
``benchmarks/results/profile.json`` (shares of self CPU time, so a loaded machine changes the
totals more than the shares).

    python benchmarks/profile_loop.py --updates 20 --plans 10
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / pkg))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from reference import reference  # noqa: E402


def _buffer(spec, env, episodes: int):  # noqa: ANN001, ANN202
    from fcdl_model.replay import EpisodeReplayBuffer

    buf = EpisodeReplayBuffer(spec, capacity=100_000, train_fraction=0.9, max_sample_time=128)
    rng = np.random.default_rng(0)
    E, T = env.num_envs, 25
    for ep in range(episodes):
        obs, _ = env.reset(seed=[ep * 100 + k for k in range(E)])
        S = np.zeros((E, T + 1, spec.state_width), np.float32)
        A = np.zeros((E, T, spec.action_width), np.float32)
        G = np.zeros((E, T, spec.num_state, spec.num_state + spec.num_action), bool)
        C = np.zeros((E, T + 1), bool)
        S[:, 0] = np.asarray(obs["state"]).reshape(E, -1)
        for t in range(T):
            a = rng.integers(0, spec.action_width, E)
            obs, *_ = env.step(a)
            S[:, t + 1] = np.asarray(obs["state"]).reshape(E, -1)
            A[:, t] = np.eye(spec.action_width)[a]
        buf.add_episodes(S, A, G, C)
    return buf


def top_ops(prof, total_n: int, rows: int) -> list[dict]:  # noqa: ANN001
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    return [
        {
            "op": e.key,
            "self_cpu_share": round(e.self_cpu_time_total / total, 4),
            "self_cpu_ms_per_call_of_phase": round(e.self_cpu_time_total / 1000 / total_n, 3),
            "calls_per_phase": round(e.count / total_n, 1),
        }
        for e in events[:rows]
    ]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--updates", type=int, default=20)
    p.add_argument("--plans", type=int, default=10)
    p.add_argument("--rows", type=int, default=15)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "profile.json"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from fcdl_model import build_model
    from fcdl_planner.cem import CEMConfig, CEMPlanner
    from fcdl_planner.mbrl import model_rollout
    from fcdl_planner.rewards import ChemicalReward
    from fcdl_sim.chemical import ChemicalVecEnv, Mechanisms, chemical_spec
    from torch.profiler import profile

    spec = chemical_spec("train")
    env = ChemicalVecEnv(10, rule="full_fork", task="train", mechanisms=Mechanisms.from_seed(1))
    buf = _buffer(spec, env, 40)
    model = build_model("fcdl", spec, None, "cpu", 1)
    opt = model.make_optimizer()
    params = model.trainable_parameters()

    def update() -> None:
        model.train()
        batch = buf.sample_sequences(256, 3, "train")
        loss, _ = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, model.config.grad_clip_norm)
        opt.step()

    planner = CEMPlanner(spec, model_rollout(model), ChemicalReward(spec), CEMConfig(), seed=0)
    obs, _ = env.reset(seed=1)
    s = torch.as_tensor(obs["state"]).reshape(10, -1)
    g = torch.as_tensor(obs["goal"])

    def plan() -> None:
        planner.plan(s, g, deterministic=False)

    result = {"command": "python benchmarks/profile_loop.py " + " ".join(argv or sys.argv[1:])}
    result["reference_before"] = reference()
    for name, fn, n in (("update", update, args.updates), ("plan", plan, args.plans)):
        for _ in range(5):
            fn()
        with profile() as prof:
            for _ in range(n):
                fn()
        result[name] = top_ops(prof, n, args.rows)
        print(f"== {name}")
        for row in result[name]:
            print(f"  {row['self_cpu_share']:6.1%}  {row['op']}")
    result["reference_after"] = reference()
    out = Path(args.out)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
