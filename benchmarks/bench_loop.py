#!/usr/bin/env python3
"""Speed of the MBRL loop: per-loop-step breakdown (env, plan, update) and per-evaluation cost.

Reports wall-clock and process-CPU seconds: on the shared 2-core machine other processes
inflate wall time; with ``--threads 1`` CPU time approximates the unloaded wall time.

Runs the real loop (``fcdl_planner.mbrl.train``) for one random warm-up episode plus
``--steps`` CEM + update loop steps with ``--num-envs`` envs and one evaluation at the end,
per model; plus planner micro-benchmarks (one CEM call for 10 envs with and without the
planner's cross-iteration memo, with the model's roll-out memo instead (the cem_node path),
and over the true dynamics). Writes
``benchmarks/results/loop.json`` with a projection of the paper's full budget (1,000 warm-up
loop steps, 15,100 CEM + update loop steps, 16 evaluations).

    nice -n 10 .venv/bin/python benchmarks/bench_loop.py --models fcdl,mlp --steps 50
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    path = str(ROOT / "ros_ws" / "src" / pkg)
    if path not in sys.path:
        sys.path.insert(0, path)

import torch  # noqa: E402
from fcdl_planner.cem import CEMConfig, CEMPlanner  # noqa: E402
from fcdl_planner.config import load_config  # noqa: E402
from fcdl_planner.mbrl import chemical_true_rollout, model_rollout, train  # noqa: E402
from fcdl_planner.rewards import ChemicalReward  # noqa: E402
from reference import reference, reference_units  # noqa: E402

# the authors' release doing one update + one 10-env CEM call, measured on this machine kind
# beside this project (issue 17 text, quiet machine)
ANCHOR = {
    "source": "authors' release, this machine kind (issue 17 text)",
    "s_per_loop_step": {"1": 3.21, "2": 1.99},  # by torch threads
    "update_s": {"1": 0.64, "2": 0.42},
    "cem_s": {"1": 2.58, "2": 1.57},
    "num_envs": 10,
}
TARGET_S_PER_STEP = 0.07  # issue 17, both cores
FULL = {"init_steps": 1000, "train_steps": 15100, "evaluations": 16}


def bench_plan(model_name: str, device: str, repeats: int) -> dict[str, float]:
    """Seconds per CEM call (10 envs, 64 x 5 x H3) on an untrained model and true dynamics."""
    from fcdl_model import build_model
    from fcdl_sim.chemical import ChemicalVecEnv, Mechanisms, chemical_spec

    spec = chemical_spec("train")
    mech = Mechanisms.from_seed(1)
    env = ChemicalVecEnv(10, rule="full_fork", task="train", mechanisms=mech)
    obs, _ = env.reset(seed=1)
    s = torch.as_tensor(obs["state"]).reshape(10, -1).to(device)
    g = torch.as_tensor(obs["goal"]).to(device)
    model = build_model(model_name, spec, None, device, 1)
    out: dict[str, float] = {}
    memo = model.rollout_memo
    # name: (rollout, planner memo, model memo); the model memo starts empty for every plan
    # (the repeats plan the same state, a loop plans a new one each step)
    rollouts = {
        "model_memo": (model_rollout(model), True, None),
        "model_no_memo": (model_rollout(model), False, None),
        "model_rollout_memo": (model_rollout(model), False, memo),
        "true_dynamics_memo": (chemical_true_rollout(mech, "full_fork", spec), True, None),
    }
    for key, (roll, dedup, model_memo) in rollouts.items():
        model.rollout_memo = model_memo
        p = CEMPlanner(
            spec, roll, ChemicalReward(spec), CEMConfig(dedup=dedup), seed=0, device=device
        )
        p.plan(s, g, deterministic=True)  # warm-up
        wall = cpu = 0.0
        for _ in range(repeats):
            if model_memo is not None:
                model_memo.clear()
            t0, c0 = time.perf_counter(), time.process_time()
            res = p.plan(s, g, deterministic=True)
            wall += time.perf_counter() - t0
            cpu += time.process_time() - c0
        out[f"{key}_wall_s"] = wall / repeats
        out[f"{key}_cpu_s"] = cpu / repeats
        out[f"{key}_rows"] = res.num_queries
    model.rollout_memo = memo
    return out


def bench_loop(
    model_name: str, steps: int, num_envs: int, device: str, threads: int, overlap: bool = False
) -> dict[str, float]:
    """Run the loop: 25 warm-up steps + ``steps`` CEM/update steps, one evaluation.
    ``overlap``: ``train.overlap`` (plan and update in two threads; the loop step is the
    main thread's wall time, the per-phase CPU split is then not meaningful)."""
    total = 25 + steps
    overrides = [
        f"model.name={model_name}",
        f"env.num_envs={num_envs}",
        "train.init_steps=25",
        f"train.total_steps={total}",
        f"train.test_freq={total}",
        f"train.checkpoint_freq={total}",
        "train.progress=false",
        f"device={device}",
        f"torch_threads={threads}",
        f"train.overlap={'true' if overlap else 'false'}",
    ]
    cfg = load_config(None, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        summary = train(cfg, Path(tmp) / "run")
        wall = time.perf_counter() - t0
    out: dict[str, float] = {"loop_steps_measured": steps, "wall_s": wall}
    for kind, tm in (("wall", summary["timing_total_s"]), ("cpu", summary["cpu_total_s"])):
        env_s = tm["env"] / total
        plan_s = tm["plan"] / steps  # warm-up acting (random) costs ~0
        update_s = tm["update"] / steps
        loop_s = env_s + plan_s + update_s
        proj = (
            FULL["init_steps"] * env_s
            + FULL["train_steps"] * loop_s
            + FULL["evaluations"] * (tm["eval"] + tm["checkpoint"])
        )
        out.update(
            {
                f"{kind}_env_s_per_step": env_s,
                f"{kind}_plan_s_per_step": plan_s,
                f"{kind}_update_s_per_step": update_s,
                f"{kind}_loop_s_per_step": loop_s,
                f"{kind}_eval_s_per_evaluation": tm["eval"],
                f"{kind}_checkpoint_s": tm["checkpoint"],
                # the anchor with as many threads as this loop keeps busy
                f"{kind}_speedup_vs_anchor": ANCHOR["s_per_loop_step"][
                    str(min(2, max(threads, 1) + int(overlap)))
                ]
                / loop_s,
                f"{kind}_meets_target": loop_s <= TARGET_S_PER_STEP,
                f"{kind}_projected_full_budget_h": proj / 3600,
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--models", default="fcdl,mlp")
    p.add_argument("--steps", type=int, default=50, help="CEM + update loop steps measured")
    p.add_argument("--num-envs", type=int, default=10)
    p.add_argument("--plan-repeats", type=int, default=5)
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--overlap", action="store_true", help="train.overlap (plan beside update)")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "loop.json"))
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    ref_before = reference()
    result: dict = {
        "command": "python benchmarks/bench_loop.py " + " ".join(argv or sys.argv[1:]),
        "reference_before": ref_before,
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpus": os.cpu_count(),
            "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "device": args.device,
            "overlap": args.overlap,
            "cuda": torch.cuda.get_device_name(0) if args.device.startswith("cuda") else None,
            "load_avg_at_start": os.getloadavg(),
        },
        "anchor": ANCHOR,
        "target_s_per_loop_step": TARGET_S_PER_STEP,
        "full_budget": FULL,
        "models": {},
    }
    for name in [m for m in args.models.split(",") if m]:
        print(f"[{name}] planner micro-benchmark ...", flush=True)
        plan = bench_plan(name, args.device, args.plan_repeats)
        print(f"[{name}] loop ({args.steps} steps, {args.num_envs} envs) ...", flush=True)
        loop = bench_loop(
            name, args.steps, args.num_envs, args.device, torch.get_num_threads(), args.overlap
        )
        loop["ref_units_per_loop_step"] = reference_units(loop["wall_loop_s_per_step"], ref_before)
        result["models"][name] = {"loop": loop, "plan_call": plan}
        print(json.dumps({name: {"loop": loop, "plan_call": plan}}, indent=1), flush=True)
    result["machine"]["load_avg_at_end"] = os.getloadavg()
    result["reference_after"] = reference()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
