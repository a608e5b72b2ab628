"""Killing the model node mid-run and starting it again: cem_node waits, recovers and the
run completes with the same rewards as without the interruption (plans are re-seeded per
step, so the re-plan is identical)."""

from __future__ import annotations

import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
from rosgraph import Graph, load_model

pytestmark = pytest.mark.ros

SIM = {"env": "chemical", "rule": "full_fork", "task": "train", "seed": 21, "mechanism_seed": 0}


def test_cem_recovers_after_model_restart(graph: Graph, tiny_checkpoint: Path) -> None:
    import torch
    from fcdl_planner.cem import CEMConfig
    from fcdl_planner.cem_node import run_in_process
    from fcdl_sim.ros.sim_core import SimConfig
    from fcdl_sim.ros.transport import UDP_ONLY_ENV

    graph.env.update(UDP_ONLY_ENV)  # SIGKILLs a reader: fcdl_sim.ros.transport says why
    model_params = {"checkpoint": str(tiny_checkpoint)}
    graph.start("model_node", model_params)
    cem = graph.start("cem_node", {"seed": 2, "min_subscribers": 2, "service_timeout": 1.0,
                                   "wait_log_period": 0.5})  # fmt: skip
    sim = graph.start("sim_node", {**SIM, "max_episodes": 3, "min_subscribers": 2})
    graph.wait_log("sim_node", r"episode 0 return", timeout=90)
    # killed now: an episode can take under 0.4 s on idle cores, so the kill lands in episode 1
    # or 2, and episode 2 still needs the model either way
    assert graph.stop("model_node", sig=signal.SIGKILL) == -signal.SIGKILL
    graph.wait_log("cem_node", r"waiting for the /rollout service|failed: /rollout", timeout=30)
    assert sim.poll() is None and cem.poll() is None
    time.sleep(1.0)
    graph.start("model_node#2", model_params)
    graph.wait_log("cem_node", r"model back after", timeout=60)
    try:
        sim.wait(timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail("the run did not complete after the restart\n" + graph.dump())
    assert sim.returncode == 0, graph.log("sim_node")
    assert cem.poll() is None, graph.log("cem_node")  # no crash
    assert graph.stop("cem_node", sig=signal.SIGTERM) == 0, graph.log("cem_node")
    assert graph.stop("model_node#2") == 0, graph.log("model_node#2")

    torch.set_num_threads(1)
    expected = run_in_process(SimConfig(**SIM), load_model(tiny_checkpoint),
                              CEMConfig(dedup=False), seed=2, episodes=3)  # fmt: skip
    logged = re.search(r"returns \[([^\]]*)\]", graph.log("sim_node")).group(1)
    assert [float(x) for x in logged.split(",")] == pytest.approx(expected, abs=1e-4)
