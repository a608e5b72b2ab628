"""The ``ros2`` verbs of the PyPI-wheel install (``.venv/bin/ros2``, written by setup.sh):
``ros2 run`` starts an installed node through the ament index, ``topic list/info/echo/hz`` and
``node list`` see the running graph, ``bag info`` counts what the bag holds, and verbs this
install lacks say so."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rosgraph import ROOT, Graph, InTestNode

pytestmark = pytest.mark.ros

# the venv's wrapper on the wheel install (scripts/setup.sh), the real CLI on a ROS install
ROS2 = ROOT / ".venv" / "bin" / "ros2"
if not ROS2.exists() and shutil.which("ros2"):
    ROS2 = Path(shutil.which("ros2"))
FIXTURE = ROOT / "tests" / "replay" / "fixtures" / "chemical_test1.mcap"


def _ros2(env: dict, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(ROS2), *args], env=env, capture_output=True, text=True, timeout=timeout
    )


def test_run_topics_nodes_and_rate(graph: Graph, ros_env: dict) -> None:
    from fcdl_msgs.msg import Action
    from fcdl_sim.chemical import chemical_spec
    from fcdl_sim.ros import qos as fq
    from fcdl_sim.ros.convert import action_to_msg

    # two /state readers below (the probe and `ros2 topic hz`): the first /state (volatile) waits
    # for both, else the one matched second may miss it and the probe never answers a state
    graph.start("sim#ros2", cmd=[str(ROS2), "run", "fcdl_sim", "sim_node", "--ros-args",
                                 "-p", "rule:=full_fork", "-p", "min_subscribers:=2"])  # fmt: skip
    graph.wait_log("sim#ros2", r"rule=full_fork task=train", 60)
    listed = _ros2(ros_env, "topic", "list", "-t")
    assert listed.returncode == 0, listed.stderr
    assert "/env_spec [fcdl_msgs/msg/EnvSpec]" in listed.stdout.splitlines()
    assert any(line.startswith("/state ") for line in listed.stdout.splitlines())
    info = _ros2(ros_env, "topic", "info", "/env_spec")
    assert info.stdout.splitlines()[:2] == ["Type: fcdl_msgs/msg/EnvSpec", "Publisher count: 1"]
    nodes = _ros2(ros_env, "node", "list")
    assert "/sim_node" in nodes.stdout.splitlines()
    echo = _ros2(ros_env, "topic", "echo", "/env_spec", "--once")
    assert echo.returncode == 0, echo.stderr
    assert "env: chemical" in echo.stdout and "rule: full_fork" in echo.stdout

    # the sim steps on each /action for its current (episode, step): answer every /state
    # at most every 50 ms (~20 Hz) and compare hz with the rate the probe itself receives
    from fcdl_msgs.msg import FactoredState

    probe = InTestNode(int(ros_env["ROS_DOMAIN_ID"]))
    hz = subprocess.Popen([str(ROS2), "topic", "hz", "/state"], env=ros_env, text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        node = probe.node
        latest: list = []
        arrivals: list[float] = []

        def on_state(msg) -> None:  # noqa: ANN001
            latest.append((msg.episode, msg.step))
            arrivals.append(time.monotonic())

        node.create_subscription(FactoredState, "/state", on_state, fq.STREAM)
        pub = node.create_publisher(Action, "/action", fq.STREAM)
        probe.spin_until(lambda: pub.get_subscription_count() > 0, 30, "the sim's /action")
        # hz is subscribed once the sim sees two /state readers
        probe.spin_until(lambda: node.count_subscribers("/state") >= 2, 60, "hz's subscription")
        spec = chemical_spec()
        a = np.eye(50, dtype=np.float32)[3]
        t_end = time.monotonic() + 8.0
        answered = None
        while time.monotonic() < t_end:
            tick = time.monotonic()
            probe.executor.spin_once(timeout_sec=0.0)
            if latest and latest[-1] != answered:
                answered = latest[-1]
                pub.publish(action_to_msg(a, spec, answered[0], answered[1]))
            time.sleep(max(0.0, tick + 0.05 - time.monotonic()))
        window = [t for t in arrivals if t >= arrivals[-1] - 5.0]
        sent_rate = (len(window) - 1) / (window[-1] - window[0])
    finally:
        hz.send_signal(signal.SIGINT)
        out, _ = hz.communicate(timeout=20)
        probe.close()
    rates = [float(x) for x in re.findall(r"average rate: ([0-9.]+)", out)]
    assert rates, out
    assert abs(rates[-1] - sent_rate) <= 0.2 * sent_rate, (rates, sent_rate)
    assert re.search(r"min: [0-9.]+s max: [0-9.]+s std dev: [0-9.]+s window: \d+", out)


def test_bag_info_counts_what_the_bag_holds(ros_env: dict, tmp_path: Path) -> None:
    from fcdl_sim.ros.mcap_io import summarize

    counts = summarize(FIXTURE)["counts"]
    for bag in (FIXTURE, _bag_dir(tmp_path)):
        res = _ros2(ros_env, "bag", "info", str(bag))
        assert res.returncode == 0, res.stderr
        got = {m[0]: int(m[1]) for m in re.findall(r"Topic: (\S+) \| Type: \S+ \| Count: (\d+)",
                                                   res.stdout)}  # fmt: skip
        assert got == counts
        assert f"Messages:          {sum(counts.values())}" in res.stdout
        assert "Storage id:        mcap" in res.stdout


def _bag_dir(tmp_path: Path) -> Path:
    bag = tmp_path / "run"
    bag.mkdir()
    (bag / "run_0.mcap").write_bytes(FIXTURE.read_bytes())
    return bag


def test_missing_verbs_and_executables_are_reported(ros_env: dict) -> None:
    res = _ros2(ros_env, "service", "list")
    assert res.returncode == 2 and "not available on this install" in res.stderr
    res = _ros2(ros_env, "run", "fcdl_sim", "no_such_node")
    assert res.returncode == 1 and "No executable found" in res.stderr
    res = _ros2(ros_env, "run", "no_such_pkg", "x")
    assert res.returncode == 1 and "Package 'no_such_pkg' not found" in res.stderr
