"""sim_node serves Magnetic (``env:=magnetic``, raw-MuJoCo backend): the closed loop over ROS
with continuous actions returns the same episode rewards as the in-process loop, and the
recorded ``/scene/markers`` and ``/scene/poses`` show the recorded state of every step."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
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
            bag = tmp_path / "magnetic_run"
            g.start("recorder", {"output": str(bag)})
            g.start("model_node", {"checkpoint": str(ckpt)})
            g.start("cem_node", {"seed": CEM_SEED, "min_subscribers": 3, **CEM})
            sim = g.start("sim_node", {**SIM, "max_episodes": EPISODES, "min_subscribers": 3})
            try:
                sim.wait(timeout=120)
            except subprocess.TimeoutExpired:
                pytest.fail("sim_node did not finish its Magnetic episodes in 120 s\n" + g.dump())
            assert sim.returncode == 0, g.dump()
            assert g.stop("recorder") == 0, g.dump()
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

    _check_scene(bag)


def _check_scene(bag: Path) -> None:
    """Every recorded state has markers and poses (same stamp) that place the ball, the box
    and the end-effector where the state says, in its colours, with the magnet arrow
    exactly when both objects are red."""
    from fcdl_sim.magnetic import scene
    from fcdl_sim.ros.mcap_io import iter_decoded

    got: dict[str, dict] = {"/state": {}, "/scene/markers": {}, "/scene/poses": {}}
    for topic, msg in iter_decoded(bag, topics=list(got)):
        header = msg.markers[0].header if topic == "/scene/markers" else msg.header
        got[topic][(header.stamp.sec, header.stamp.nanosec)] = msg
    states = got["/state"]
    assert len(states) == EPISODES * (SIM["max_steps"] + 1)
    assert set(got["/scene/markers"]) == set(got["/scene/poses"]) == set(states)
    for stamp, state in states.items():
        s = np.asarray(state.state, dtype=np.float64)
        markers = {m.id: m for m in got["/scene/markers"][stamp].markers}
        poses = got["/scene/poses"][stamp]
        assert poses.header.frame_id == markers[0].header.frame_id == "sim"
        top = scene.TABLE_TOP_Z
        expected = [(*s[2:4], top + scene.BALL_RADIUS), (*s[6:8], top + scene.BOX_HALF_SIZE),
                    tuple(s[8:11])]  # fmt: skip
        for pose, xyz, marker_id in zip(poses.poses, expected, (0, 1, 2)):
            p = (pose.position.x, pose.position.y, pose.position.z)
            assert p == pytest.approx(xyz, abs=1e-6)
            m = markers[marker_id].pose.position
            assert (m.x, m.y, m.z) == pytest.approx(xyz, abs=1e-6)
        ball_red, box_red = s[0] > s[1], s[4] > s[5]
        for marker_id, red in ((0, ball_red), (1, box_red)):
            c = markers[marker_id].color
            want = scene.COLOUR_RGBA[scene.RED if red else scene.BLACK]
            assert (c.r, c.g, c.b, c.a) == pytest.approx(want, abs=1e-6)
        arrow = markers[4]
        assert arrow.action == (0 if ball_red and box_red else 2)  # ADD / DELETE
        if ball_red and box_red:
            tip = arrow.points[1]
            assert (tip.x, tip.y) == pytest.approx(tuple(s[6:8]), abs=1e-6)
