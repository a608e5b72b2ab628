"""Closed loop over ROS (sim + model + cem + recorder processes) against the in-process
evaluation with the same checkpoint and seeds, and the run's MCAP log: the custom topics,
and beside them ``/lcg/image`` (on every change of the graph: the latest shows ``/lcg``'s),
``/lcg/codes/image`` and every node's ``/diagnostics`` with the documented keys."""

from __future__ import annotations

import hashlib
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosgraph import Graph, load_model, require_workspace, ros_environment

pytestmark = pytest.mark.ros

EPISODES = 2
SIM = {"env": "chemical", "rule": "full_fork", "task": "test1", "noise": 100.0, "seed": 11,
       "mechanism_seed": 0}  # fmt: skip
CEM_SEED = 5


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory, tiny_checkpoint: Path):
    """One recorded closed-loop run of EPISODES episodes (own ROS domain)."""
    require_workspace()
    tmp = tmp_path_factory.mktemp("closed_loop")
    mcap = tmp / "run.mcap"
    with ros_environment(tmp / "ros_log") as env:
        g = Graph(env, tmp)
        try:
            g.start("recorder", {"output": str(mcap)})
            g.start("model_node", {"checkpoint": str(tiny_checkpoint), "min_lcg_subscribers": 1})
            g.start("cem_node", {"seed": CEM_SEED, "min_subscribers": 3})
            sim = g.start("sim_node", {**SIM, "max_episodes": EPISODES, "min_subscribers": 3})
            try:
                sim.wait(timeout=120)
            except subprocess.TimeoutExpired:
                pytest.fail("sim_node did not finish its episodes in 120 s\n" + g.dump())
            codes = {k: g.stop(k) for k in ("cem_node", "model_node")}
            codes["recorder"] = g.stop("recorder", sig=signal.SIGTERM)  # finishes on SIGTERM too
            codes["sim_node"] = sim.returncode
            logs = {k: g.log(k) for k in g.procs}
        finally:
            g.close()
    return {"mcap": mcap, "codes": codes, "logs": logs, "checkpoint": tiny_checkpoint}


def test_all_nodes_exit_cleanly(run) -> None:
    assert run["codes"] == {"sim_node": 0, "cem_node": 0, "model_node": 0, "recorder": 0}, run[
        "logs"
    ]


def test_exit_lines_give_the_node_graph_benchmark_its_breakdown(run, repo_module, summary):
    """benchmarks/bench_ros.py reads where a step goes from the two nodes' exit lines."""
    bench = repo_module("benchmarks/bench_ros.py")
    b = bench.exit_breakdown(run["logs"]["cem_node"], run["logs"]["model_node"])
    assert b["plans"] == len(summary["actions"]) > 0
    assert b["rollout_calls"] == 5 * b["plans"]  # default CEM: 5 iterations, one call each
    assert b["rollout_callback_ms"] > 0 and b["plan_ms"] > 0
    assert 0 <= b["memo_rows"]["reused"] <= b["memo_rows"]["needed"]


def _summary(path: Path) -> dict:
    """Decode the MCAP in a fresh interpreter and prove rclpy was never imported there."""
    code = (
        "import json, sys\n"
        "from fcdl_sim.ros.mcap_io import summarize\n"
        f"s = summarize({str(path)!r})\n"
        "assert 'rclpy' not in sys.modules, 'rclpy was imported'\n"
        "print(json.dumps(s))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)  # fmt: skip
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.fixture(scope="module")
def summary(run) -> dict:
    return _summary(run["mcap"])


def test_rewards_equal_in_process_evaluation(run, summary) -> None:
    import torch
    from fcdl_planner.cem import CEMConfig
    from fcdl_planner.cem_node import run_in_process
    from fcdl_sim.ros.sim_core import SimConfig

    torch.set_num_threads(1)
    model = load_model(run["checkpoint"])
    actions: list[list[int]] = []
    returns = run_in_process(
        SimConfig(**SIM),
        model,
        CEMConfig(dedup=False),
        seed=CEM_SEED,
        episodes=EPISODES,
        on_step=lambda rec, act: actions.append([rec.episode, rec.step, *map(int, act)]),
    )
    assert len(summary["returns"]) == EPISODES
    assert summary["returns"] == pytest.approx(returns, abs=1e-6)
    assert summary["actions"] == actions  # the same action at every step
    logged = re.search(r"returns \[([^\]]*)\]", run["logs"]["sim_node"]).group(1)
    assert [float(x) for x in logged.split(",")] == pytest.approx(returns, abs=1e-4)


def test_mcap_layout_and_qos_metadata(summary) -> None:
    from fcdl_sim.ros.topics import TOPICS

    assert summary["profile"] == "ros2"
    assert summary["schemas"] == {
        "/env_spec": "fcdl_msgs/msg/EnvSpec",
        "/state": "fcdl_msgs/msg/FactoredState",
        "/action": "fcdl_msgs/msg/Action",
        "/lcg": "fcdl_msgs/msg/LocalCausalGraph",
        "/lcg/image": "sensor_msgs/msg/Image",
        "/lcg/codes/image": "sensor_msgs/msg/Image",
        "/scene/markers": "visualization_msgs/msg/MarkerArray",
        "/scene/poses": "geometry_msgs/msg/PoseArray",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    latched = {"/env_spec", "/lcg", "/lcg/image", "/lcg/codes/image"}
    for topic in TOPICS:
        (qos,) = summary["qos"][topic]
        assert qos["reliability"] == "reliable"
        assert qos["history"] == "keep_last"
        assert qos["durability"] == ("transient_local" if topic in latched else "volatile")
        if topic in latched:
            assert qos["depth"] == 1
        assert summary["type_hash"][topic].startswith("RIHS01_")


def test_mcap_counts_match_published(run, summary) -> None:
    steps = EPISODES * 25
    expected = {"/env_spec": 1, "/state": steps + EPISODES, "/action": steps, "/lcg": steps,
                "/lcg/codes/image": 1}  # fmt: skip
    counts = dict(summary["counts"])
    assert counts.pop("/diagnostics") >= 4  # every node at ~1 Hz (asserted per node below)
    assert 2 <= counts.pop("/lcg/image") <= steps  # when the graph changes (test below)
    assert counts == expected
    # the summary's Statistics record; Chemical has no /scene: channels without messages
    assert summary["statistics"] == {**summary["counts"], "/scene/markers": 0,
                                     "/scene/poses": 0}  # fmt: skip
    logs = run["logs"]
    published_states = int(re.search(r"published (\d+) states", logs["sim_node"]).group(1))
    published_actions = int(re.search(r"published (\d+) actions", logs["cem_node"]).group(1))
    published_lcgs = int(re.search(r"published (\d+) LCGs", logs["model_node"]).group(1))
    assert (published_states, published_actions, published_lcgs) == (
        expected["/state"], expected["/action"], expected["/lcg"],
    )  # fmt: skip
    assert all(0 <= c < 8 for c in summary["codes"])  # TINY_FCDL codebook_size


@pytest.fixture(scope="module")
def decoded(run) -> dict[str, list]:
    """Every recorded message by topic (mcap_ros2 decoding)."""
    from fcdl_sim.ros.mcap_io import iter_decoded

    out: dict[str, list] = {}
    for topic, msg in iter_decoded(run["mcap"]):
        out.setdefault(topic, []).append(msg)
    return out


def _stamp(msg) -> tuple[int, int]:  # noqa: ANN001
    return (int(msg.header.stamp.sec), int(msg.header.stamp.nanosec))


def test_lcg_image_shows_the_lcg_of_every_step(run, decoded) -> None:
    """An image goes out exactly when the graph changes, with the header of that step's
    /lcg; so the latest image at every step shows that step's graph."""
    from fcdl_model.metrics import code_graphs
    from fcdl_sim.ros.convert import lcg_adjacency
    from fcdl_sim.ros.lcg_image import decode, pixels_of, read_mosaic

    lcgs, images = decoded["/lcg"], decoded["/lcg/image"]
    assert len(lcgs) == EPISODES * 25
    by_stamp = {_stamp(m): m for m in images}
    assert len(by_stamp) == len(images)
    graphs = [lcg_adjacency(m) for m in lcgs]
    changed = [k for k, g in enumerate(graphs) if k == 0 or not np.array_equal(g, graphs[k - 1])]
    assert [_stamp(m) for m in images] == [_stamp(lcgs[k]) for k in changed]
    shown = None
    for lcg, graph in zip(lcgs, graphs):  # the image a viewer shows at each step
        shown = by_stamp.get(_stamp(lcg), shown)
        assert shown.header.frame_id == lcg.header.frame_id == "model"
        assert np.array_equal(decode(shown), graph), (lcg.episode, lcg.step)
    assert len({decode(m).tobytes() for m in images}) >= 2  # more than one graph is shown

    (codes_image,) = decoded["/lcg/codes/image"]
    graphs = code_graphs(load_model(run["checkpoint"]))
    shown = read_mosaic(pixels_of(codes_image), count=len(graphs))
    assert np.array_equal(shown, graphs)
    for lcg in lcgs:  # FCDL: the graph of a step is the graph of its code
        assert np.array_equal(shown[lcg.code], lcg_adjacency(lcg))


def test_diagnostics_carry_the_documented_keys(run, decoded) -> None:
    from fcdl_sim.ros.health import DIAGNOSTIC_KEYS, STATUS_NAMES

    by_node: dict[str, list[dict[str, str]]] = {n: [] for n in DIAGNOSTIC_KEYS}
    names = {v: k for k, v in STATUS_NAMES.items()}
    for array in decoded["/diagnostics"]:
        for status in array.status:
            values = [(kv.key, kv.value) for kv in status.values]
            assert [k for k, _ in values] == list(DIAGNOSTIC_KEYS[names[status.name]])
            assert status.hardware_id == "fcdl" and status.level in (0, 1)
            by_node[names[status.name]].append(dict(values))
    assert all(by_node.values()), {n: len(v) for n, v in by_node.items()}
    steps = EPISODES * 25
    sim = by_node["sim_node"][-1]  # published when the last episode ended
    assert (sim["env"], sim["task"], sim["episodes_finished"]) == ("chemical", "test1", "2")
    assert int(sim["states_published"]) == steps + EPISODES
    assert (sim["actions_dropped"], sim["resets_served"]) == ("0", "0")
    model = by_node["model_node"][-1]
    assert (model["model"], model["checkpoint"]) == ("fcdl", str(run["checkpoint"]))
    digest = hashlib.sha256(Path(run["checkpoint"]).read_bytes()).hexdigest()
    assert model["checkpoint_sha256"] == digest
    assert (model["codebook_size"], model["online_learning"]) == ("8", "false")
    assert int(model["rollout_requests"]) >= 1 and model["inputs_dropped"] == "0"
    cem = by_node["cem_node"][-1]
    assert (cem["horizon"], cem["num_candidates"], cem["num_iters"]) == ("3", "64", "5")
    assert cem["rollout_timeouts"] == "0" and cem["waiting_for_model"] == "false"
    rec = by_node["recorder"][-1]
    assert rec["output"] == str(run["mcap"]) and int(rec["messages"]) > steps


def test_demo_png_holds_the_pixels_of_the_last_lcg_image(run, decoded, tmp_path) -> None:
    import matplotlib.image as mpimg
    from fcdl_model.tools.lcg_png import write_pngs
    from fcdl_sim.ros.lcg_image import pixels_of

    written = write_pngs(run["mcap"], tmp_path)
    names = {"/lcg/image": "lcg_last_step.png", "/lcg/codes/image": "lcg_codes.png"}
    for topic, name in names.items():
        assert written[topic] == tmp_path / name
        png = np.round(mpimg.imread(written[topic]) * 255).astype(np.uint8)
        assert np.array_equal(png[..., :3], pixels_of(decoded[topic][-1]))
        assert np.all(png[..., 3] == 255)
