"""sim_node serves Magnetic (``env:=magnetic``, raw-MuJoCo backend): the closed loop over ROS
with continuous actions returns the same episode rewards as the in-process loop."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
from rosgraph import Graph, load_model, require_workspace, ros_environment

pytestmark = pytest.mark.ros

SIM = {"env": "magnetic", "backend": "mujoco", "task": "train", "seed": 3, "max_steps": 8}
CEM = {"horizon": 1, "num_candidates": 16, "num_elites": 8, "num_iters": 2, "epsilon": 0.0}
CEM_SEED = 4
EPISODES = 2


def _magnetic_checkpoint(path: Path) -> Path:
    """A small untrained Magnetic FCDL with its continuous scaling fitted on random data."""
    import numpy as np
    import torch
    from fcdl_model import build_model
    from fcdl_model.checkpoint import save_checkpoint
    from fcdl_model.config import env_model_defaults
    from fcdl_model.magnetic_eval import collect_magnetic

    torch.set_num_threads(1)
    spec, data = collect_magnetic("train", "mujoco", 100, np.random.default_rng(0))
    small = {"feature_dim": 16, "head_dims": [16, 16], "vq_encode_dims": [16], "codebook_size": 4}
    model = build_model("fcdl", spec, {**env_model_defaults("magnetic", "fcdl"), **small}, seed=0)
    states = torch.as_tensor(data["states"][:, :-1].reshape(-1, spec.state_width))
    nxt = torch.as_tensor(data["states"][:, 1:].reshape(-1, spec.state_width))
    actions = torch.as_tensor(data["actions"].reshape(-1, spec.action_width))
    model.fit_normalization(states, actions, nxt)
    return save_checkpoint(path, model)


def test_magnetic_closed_loop_equals_in_process(tmp_path: Path) -> None:
    require_workspace()
    ckpt = _magnetic_checkpoint(tmp_path / "magnetic_fcdl.pt")
    with ros_environment(tmp_path / "ros_log") as env:
        g = Graph(env, tmp_path)
        try:
            g.start("model_node", {"checkpoint": str(ckpt)})
            g.start("cem_node", {"seed": CEM_SEED, "min_subscribers": 2, **CEM})
            sim = g.start("sim_node", {**SIM, "max_episodes": EPISODES, "min_subscribers": 2})
            try:
                sim.wait(timeout=120)
            except subprocess.TimeoutExpired:
                pytest.fail("sim_node did not finish its Magnetic episodes in 120 s\n" + g.dump())
            assert sim.returncode == 0, g.dump()
            log = g.log("sim_node")
        finally:
            g.close()
    logged = re.search(r"returns \[([^\]]*)\]", log).group(1)
    ros_returns = [float(x) for x in logged.split(",")]

    import torch
    from fcdl_planner.cem import CEMConfig
    from fcdl_planner.cem_node import run_in_process
    from fcdl_sim.ros.sim_core import SimConfig

    torch.set_num_threads(1)
    returns = run_in_process(
        SimConfig(**SIM),
        load_model(ckpt),
        CEMConfig(**CEM, dedup=False),
        seed=CEM_SEED,
        episodes=EPISODES,
    )
    assert len(ros_returns) == EPISODES
    assert ros_returns == pytest.approx(returns, abs=1e-3)
    assert all(0.0 <= r <= SIM["max_steps"] for r in returns)
