"""Fault injection on real node processes (own ROS_DOMAIN_ID, loopback): a SIGKILLed recorder
leaves a bag that ``reindex`` recovers and both ``mcap`` and ``rosbags`` read, holding all but
the last ~1 s of what a reference recorder got; a recorder stopped mid-run (two SIGINTs 20 ms
apart) exits 0 with a finished bag and the loop keeps going; a 500-request flood is answered
in full; an oversize request is refused and its memory given back; overflowing states are
refused; fatal mismatches stop the node with exit 2 naming the parameter; SIGUSR1 makes a node
print its threads' stacks and go on."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from rosgraph import Graph, InTestNode

pytestmark = pytest.mark.ros

FLUSH_PERIOD = 1.0
SLACK_S = 0.3  # timer/scheduling slack on the 2-core machine on top of the flush period


def _key(m) -> tuple[str, bytes]:
    return m.topic, bytes(m.data)


def _rosbags_count(bag: Path) -> int:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        return sum(1 for _ in reader.messages())


def _both_heard(*bags: list, slack_ns: int) -> dict[str, int]:
    """Per topic, ``slack_ns`` after the time by which every one of ``bags`` had heard it (the
    latest of their first receive times); a topic one of them never heard is left out."""
    firsts: list[dict[str, int]] = [{} for _ in bags]
    for first, bag in zip(firsts, bags):
        for m in bag:
            first[m.topic] = min(first.get(m.topic, m.log_time), m.log_time)
    common = set.intersection(*(set(f) for f in firsts))
    return {t: max(f[t] for f in firsts) + slack_ns for t in common}


def _rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError("no VmRSS")


def test_recorder_kill_and_stop_mid_run(graph: Graph, tiny_checkpoint: Path, tmp_path: Path):
    from fcdl_sim.ros.bag import is_finished, read_records, reindex
    from fcdl_sim.ros.mcap_io import iter_raw, mcap_file
    from fcdl_sim.ros.transport import UDP_ONLY_ENV
    from mcap.records import Message

    graph.env.update(UDP_ONLY_ENV)  # SIGKILLs a reader: fcdl_sim.ros.transport says why
    ref, killed, stopped = (tmp_path / n for n in ("ref", "killed", "stopped"))
    for key, out in (("recorder#ref", ref), ("recorder#killed", killed),
                     ("recorder#stopped", stopped)):  # fmt: skip
        graph.start(key, {"output": str(out), "flush_period": FLUSH_PERIOD})
    for key in ("recorder#ref", "recorder#killed", "recorder#stopped"):
        graph.wait_log(key, r"recording", timeout=60)
    graph.start("model_node", {"checkpoint": str(tiny_checkpoint)})
    # every reader (sim, model, 3 recorders) must be there before the first action ...
    cem = graph.start("cem_node", {"min_subscribers": 5, "num_iters": 2})
    # 20 episodes: on idle cores 8 took ~2 s, less than the kill and stop below need
    sim = graph.start("sim_node", {"max_episodes": 20, "min_subscribers": 5, "seed": 4})
    graph.wait_log("sim_node", r"episode 0 return", timeout=90)
    time.sleep(1.5)
    kill_ns = time.time_ns()
    assert graph.stop("recorder#killed", sig=signal.SIGKILL) == -signal.SIGKILL
    time.sleep(0.5)
    # ... but losing readers mid-run stops nothing: a double SIGINT 20 ms apart
    rec = graph.procs["recorder#stopped"]
    rec.send_signal(signal.SIGINT)
    time.sleep(0.02)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(timeout=30) == 0, graph.log("recorder#stopped")
    stop_ns = time.time_ns()
    try:
        sim.wait(timeout=180)
    except subprocess.TimeoutExpired:
        pytest.fail("the loop stalled after the recorders went away\n" + graph.dump())
    assert sim.returncode == 0, graph.log("sim_node")
    assert "control goes on" in graph.log("cem_node")
    assert cem.poll() is None
    assert graph.stop("recorder#ref") == 0, graph.log("recorder#ref")

    reference = list(iter_raw(ref))
    # publish_time is the writer's send time (DDS source timestamp), log_time the receipt
    assert all(m.publish_time <= m.log_time for m in reference)
    assert sum(m.publish_time < m.log_time for m in reference) > len(reference) // 2
    actions_after = [m for m in reference if m.topic == "/action" and m.log_time > stop_ns]
    assert len(actions_after) > 25, "actions did not keep flowing after the recorder stopped"
    assert is_finished(mcap_file(stopped)) and _rosbags_count(stopped) > 0

    # the killed bag: readable by mcap's stream reader as it is, complete after reindex
    f = mcap_file(killed)
    assert f.stat().st_size > 0 and not is_finished(f)
    raw, _cut = read_records(f)
    in_file = sum(isinstance(r, Message) for r in raw)
    assert in_file > 50
    recovered = reindex(killed)
    assert [r.messages for r in recovered] == [in_file]
    in_killed = list(iter_raw(killed))
    kept = {_key(m) for m in in_killed}
    assert len(kept) == in_file == _rosbags_count(killed)
    # /diagnostics flow from each process's start, before discovery has matched every
    # recorder (a recorder even hears its own): which of them a recorder holds depends on
    # discovery, not on flushing, so the comparison with the reference leaves them out; on
    # the other topics it starts, per topic, once both recorders heard it (discovery matches
    # each topic at its own time: one recorder may hear /lcg 0.4 s before the other)
    reference = [m for m in reference if m.topic != "/diagnostics"]
    in_killed = [m for m in in_killed if m.topic != "/diagnostics"]
    both = _both_heard(reference, in_killed, slack_ns=int(SLACK_S * 1e9))
    got = {_key(m) for m in in_killed if m.log_time >= both.get(m.topic, kill_ns)}
    assert got <= {_key(m) for m in reference}  # nothing invented
    lost = [m for m in reference if both.get(m.topic, kill_ns) <= m.log_time <= kill_ns
            and _key(m) not in kept]  # fmt: skip
    oldest_lost_age = max((kill_ns - m.log_time for m in lost), default=0) / 1e9
    print(f"killed bag: {in_file} of {len(reference)} reference messages; {len(lost)} received "
          f"before the kill lost, the oldest {oldest_lost_age:.2f} s before it")  # fmt: skip
    assert oldest_lost_age <= FLUSH_PERIOD + SLACK_S, (len(lost), oldest_lost_age)


def test_flood_oversize_and_overflow(graph: Graph, ros_env: dict, tiny_checkpoint: Path):
    from fcdl_model.ros.serve import MAX_ROWS
    from fcdl_msgs.srv import Predict, ResetEnv, Rollout
    from fcdl_sim.ros import qos as fq
    from fcdl_sim.ros.topics import QosSpec

    model = graph.start("model_node", {"checkpoint": str(tiny_checkpoint)})
    graph.start("sim_node", {"min_subscribers": 0, "seed": 1})
    probe = InTestNode(int(ros_env["ROS_DOMAIN_ID"]))
    deep = fq.profile(QosSpec(depth=1000))
    try:
        node = probe.node
        roll = node.create_client(Rollout, "/rollout", qos_profile=deep)
        pred = node.create_client(Predict, "/predict", qos_profile=deep)
        reset = node.create_client(ResetEnv, "/reset", qos_profile=deep)
        probe.spin_until(lambda: roll.service_is_ready() and reset.service_is_ready(), 60,
                         "the services")  # fmt: skip
        rng = np.random.default_rng(0)

        def rollout_req(B: int, H: int) -> Rollout.Request:
            req = Rollout.Request()
            req.batch_size, req.horizon = B, H
            req.states = np.eye(5, dtype=np.float32)[rng.integers(0, 5, 10)].ravel()
            req.actions = np.eye(50, dtype=np.float32)[rng.integers(0, 50, B * H)].ravel()
            return req

        # 500 valid /rollout and 500 /reset requests in ~5 s: every one answered
        futures = []
        for i in range(500):
            futures.append(roll.call_async(rollout_req(8, 3)))
            r = ResetEnv.Request()
            r.seed, r.task = i, ""
            futures.append(reset.call_async(r))
            probe.executor.spin_once(timeout_sec=0.01)
        probe.spin_until(lambda: all(f.done() for f in futures), 120, "1000 answers")
        assert sum(f.result().success for f in futures) == 1000

        # the largest legal request answers; one row more is refused naming the limit
        assert probe.call(roll, rollout_req(MAX_ROWS // 64, 64), timeout=60).success
        over = probe.call(roll, rollout_req(MAX_ROWS // 64 + 1, 64))
        assert not over.success and f"exceeds the limit of {MAX_ROWS}" in over.message

        # finite but overflowing states: refused, never answered with NaN
        big = Predict.Request()
        big.batch_size = 1
        big.states = np.full(50, 3.4e38, dtype=np.float32)
        big.actions = np.eye(50, dtype=np.float32)[3]
        ans = probe.call(pred, big)
        assert not ans.success and "magnitude" in ans.message, ans.message

        # 10^6-row requests (200 MB of actions each): refused; the node's memory stays bounded
        # (what the DDS layer keeps of the received payload, at most one such buffer)
        def huge_request() -> int:
            huge = Rollout.Request()
            huge.batch_size, huge.horizon = 1_000_000, 1
            huge.states = np.eye(5, dtype=np.float32)[rng.integers(0, 5, 10)].ravel()
            huge.actions = np.zeros(1_000_000 * 50, dtype=np.float32)
            ans = probe.call(roll, huge, timeout=120)
            assert not ans.success and "exceeds the limit" in ans.message
            time.sleep(1.5)  # the trim timer runs after the callback released the request
            return _rss_kb(model.pid)

        before = _rss_kb(model.pid)
        after1 = huge_request()
        after2 = huge_request()
        print(f"model_node RSS (KiB): before {before}, after one {after1}, after two {after2}")
        assert after1 - before < 300_000, (before, after1)  # KiB; the payload was 200 MB
        assert after2 - after1 < 50_000, (after1, after2)  # a second one holds no more
        assert probe.call(roll, rollout_req(8, 3)).success  # still serving
    finally:
        probe.close()
    assert graph.stop("model_node") == 0
    assert graph.stop("sim_node") == 0


def _nine_node_checkpoint(path: Path) -> Path:
    import torch
    from fcdl_model import build_model
    from fcdl_model.checkpoint import save_checkpoint
    from fcdl_sim.chemical import chemical_spec
    from fcdl_sim.spec import FactoredSpec

    torch.set_num_threads(1)
    full = chemical_spec()
    spec = FactoredSpec(state=full.state[:9], action=full.action, task="train", env="chemical")
    save_checkpoint(path, build_model("mlp", spec, config={"hidden_dims": [8]}, seed=0))
    return path


def test_checkpoint_spec_mismatch_is_fatal(graph: Graph, tmp_path: Path) -> None:
    ckpt = _nine_node_checkpoint(tmp_path / "nine.pt")
    model = graph.start("model_node", {"checkpoint": str(ckpt)})
    graph.wait_log("model_node", r"loaded", timeout=60)
    graph.start("sim_node", {"min_subscribers": 0})
    try:
        assert model.wait(timeout=60) == 2, graph.log("model_node")
    except subprocess.TimeoutExpired:
        pytest.fail("model_node served on with a mismatched checkpoint\n" + graph.dump())
    log = graph.log("model_node")
    assert "parameter 'checkpoint'" in log and "state: 9 variables != 10" in log, log


def test_planner_over_the_model_limit_is_fatal(graph: Graph, tiny_checkpoint: Path) -> None:
    graph.start("model_node", {"checkpoint": str(tiny_checkpoint), "max_request_rows": 64})
    cem = graph.start("cem_node", {"min_subscribers": 0})  # 64 candidates x 3 = 192 rows
    graph.start("sim_node", {"min_subscribers": 2})
    try:
        assert cem.wait(timeout=90) == 2, graph.log("cem_node")
    except subprocess.TimeoutExpired:
        pytest.fail("cem_node retried a refused request instead of failing\n" + graph.dump())
    log = graph.log("cem_node")
    assert "parameter 'num_candidates'" in log and "exceeds the limit of 64" in log, log


def test_sigusr1_prints_every_threads_stack_and_the_node_goes_on(graph: Graph) -> None:
    """A node asked with SIGUSR1 (what the graph's failure dump sends) writes its threads'
    Python stacks to its log and keeps running; SIGINT still ends it with 0."""
    proc = graph.start("model_node")
    graph.wait_log("model_node", r"waiting for /env_spec", timeout=60)
    proc.send_signal(signal.SIGUSR1)
    graph.wait_log("model_node", r"(?s)Current thread.*in run_node", timeout=10)
    time.sleep(0.5)
    assert proc.poll() is None
    assert graph.stop("model_node") == 0, graph.log("model_node")


def _shm_segments(pid: int) -> int:
    """How many Fast DDS shared-memory segments the process maps."""
    return sum("/dev/shm/fastrtps_" in line for line in Path(f"/proc/{pid}/maps").open())


def test_udp_only_env_maps_no_shared_memory(graph: Graph) -> None:
    """fcdl_sim.ros.transport.UDP_ONLY_ENV (the reader-killing tests' setting) keeps Fast DDS
    off shared memory, which the default LOCALHOST discovery range always adds."""
    from fcdl_sim.ros.transport import UDP_ONLY_ENV

    default = graph.start("model_node#default")
    graph.wait_log("model_node#default", r"waiting for /env_spec", timeout=60)
    assert _shm_segments(default.pid) > 0  # the default maps it: the check below can fail
    graph.env.update(UDP_ONLY_ENV)
    udp = graph.start("model_node#udp")
    graph.wait_log("model_node#udp", r"waiting for /env_spec", timeout=60)
    assert _shm_segments(udp.pid) == 0
    assert graph.stop("model_node#udp") == 0 and graph.stop("model_node#default") == 0
