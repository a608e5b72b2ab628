"""sim_node's /reset service and lock-step filtering; model_node's online learning with
periodic checkpoints."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rosgraph import Graph, InTestNode, load_model

pytestmark = pytest.mark.ros


def test_reset_service_and_lock_step(graph: Graph, ros_env: dict) -> None:
    from fcdl_msgs.msg import Action, EnvSpec, FactoredState
    from fcdl_msgs.srv import ResetEnv
    from fcdl_sim.ros import qos as fq

    sim = graph.start("sim_node", {"task": "train", "seed": 3, "max_episodes": 4,
                                   "min_subscribers": 1})  # fmt: skip
    probe = InTestNode(int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = probe.node
        states: list = []
        specs: list = []
        node.create_subscription(FactoredState, "/state", states.append, fq.STREAM)
        node.create_subscription(EnvSpec, "/env_spec", specs.append, fq.LATCHED)
        act_pub = node.create_publisher(Action, "/action", fq.STREAM)
        cli = node.create_client(ResetEnv, "/reset")
        probe.spin_until(lambda: states and specs and cli.service_is_ready(), 30, "sim_node")
        assert (states[0].episode, states[0].step) == (0, 0) and specs[-1].task == "train"
        probe.spin_until(lambda: act_pub.get_subscription_count() > 0, 10, "/action reader")

        def reset(seed: int, task: str):
            req = ResetEnv.Request()
            req.seed, req.task = seed, task
            return probe.call(cli, req)

        r1 = reset(5, "test2")
        assert r1.success, r1.message
        assert (r1.state.episode, r1.state.step) == (1, 0)
        assert list(r1.state.match) == [0, 5, 6, 7, 8, 9]  # test2: root + nodes 5..9
        probe.spin_until(lambda: specs[-1].task == "test2", 10, "the new latched env spec")
        r2 = reset(5, "")  # same seed, same task: the same (noisy) observation
        assert r2.success and r2.state.episode == 2
        assert np.array_equal(np.asarray(r2.state.state), np.asarray(r1.state.state))
        bad = reset(-1, "test9")
        assert not bad.success and "reset failed" in bad.message

        # lock-step: an answer to an old state is ignored, the current one steps
        n = len(states)
        old = Action()
        old.episode, old.step, old.discrete = 0, 0, [7]
        act_pub.publish(old)
        cur = Action()
        cur.episode, cur.step, cur.discrete = 2, 0, [7]
        act_pub.publish(cur)
        probe.spin_until(lambda: any((s.episode, s.step) == (2, 1) for s in states), 10,
                         "the step of episode 2")  # fmt: skip
        time.sleep(0.3)
        probe.executor.spin_once(timeout_sec=0.1)
        new = [(s.episode, s.step) for s in states[n:]]
        assert new.count((2, 1)) == 1 and all(e == 2 for e, _ in new), new
        last = reset(1, "")
        assert last.success and last.state.episode == 3
        over = reset(1, "")  # max_episodes (4) already started
        assert not over.success and "max_episodes" in over.message
    finally:
        probe.close()
    assert sim.poll() is None
    assert graph.stop("sim_node") == 0


def test_online_learning_writes_checkpoints(graph: Graph, tiny_checkpoint: Path, tmp_path):
    import torch

    out = tmp_path / "online" / "model.pt"
    graph.start("model_node", {"checkpoint": str(tiny_checkpoint), "online_learning": True,
                               "warmup": 4, "batch_size": 8, "checkpoint_every": 5,
                               "checkpoint_out": str(out)})  # fmt: skip
    graph.start("cem_node", {"min_subscribers": 2, "num_iters": 2})
    sim = graph.start("sim_node", {"max_episodes": 1, "min_subscribers": 2, "seed": 9})
    try:
        sim.wait(timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("episode did not finish\n" + graph.dump())
    graph.wait_log("model_node", r"checkpoint after 20 updates", timeout=30)
    assert graph.stop("cem_node") == 0
    assert graph.stop("model_node") == 0, graph.log("model_node")
    assert "22 updates" in graph.log("model_node")  # one per transition from the 4th (warmup)
    trained, base = load_model(out), load_model(tiny_checkpoint)
    diff = [not torch.equal(a, b) for a, b in zip(trained.parameters(), base.parameters())]
    assert any(diff)


def test_online_learning_skips_noisy_states(graph: Graph, tiny_checkpoint: Path, tmp_path):
    out = tmp_path / "noisy" / "model.pt"
    params = {"checkpoint": str(tiny_checkpoint), "online_learning": True, "warmup": 1,
              "batch_size": 4, "checkpoint_out": str(out)}  # fmt: skip
    graph.start("model_node", params)
    graph.start("cem_node", {"min_subscribers": 2, "num_iters": 1})
    sim = graph.start("sim_node", {"task": "test1", "max_episodes": 1, "min_subscribers": 2})
    try:
        sim.wait(timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("episode did not finish\n" + graph.dump())
    assert graph.stop("cem_node") == 0
    assert graph.stop("model_node") == 0, graph.log("model_node")
    # test1 corrupts nodes 1-2 in every observation: all 25 transitions skipped, none learned
    assert "0 updates, skipped_noisy 25" in graph.log("model_node"), graph.log("model_node")
    assert "corrupted (noisy-sensor) state" in graph.log("model_node")
