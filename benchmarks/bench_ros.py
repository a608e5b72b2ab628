"""Node-graph speed: closed-loop rate over ROS vs in-process, and /rollout latency.

``python benchmarks/bench_ros.py [--episodes 2] [--repeats 3] [--calls 100]`` (sourced env) writes
``benchmarks/results/ros.json``:

* ``closed_loop``: steps per second of sim_node + model_node + cem_node (+ recorder) as
  separate processes (from the recorded /state log times), and of the same loop in one
  process (``fcdl_planner.cem_node.run_in_process``: same env, CEM and model code), for the
  default-size FCDL model and a tiny one (to show the transport overhead apart from the
  model's compute); default CEM (H=3, 64 candidates, 5 iterations, one /rollout call per
  iteration);
* ``rollout_latency_ms``: round trip of one CEM iteration's /rollout request (64 x 3, shared
  start state) over the service vs the same computation in-process.

The default and tiny models are untrained; the compute per call does not depend on the
weights, but how many rows the roll-out memo (``fcdl_model.rollout_memo``, on unless
``--no-memo``) can reuse depends on the predictions, so ``--trained CKPT`` adds a trained
model to the closed-loop runs. The machine is shared, so the load average is recorded next
to the numbers.

``--compare-std-topics`` measures instead what the standard topics cost (``/lcg/image``,
``/lcg/codes/image``, every node's ``/diagnostics``, all recorded): closed-loop runs over ROS
with them on (the default) and off (model_node ``publish_lcg_image:=false``, every node
``diagnostics_period:=0.0``, the recorder on the four fcdl topics only), alternating on/off
``--repeats`` times per model, and writes ``benchmarks/results/ros_std_topics.json`` with
the rates, the on/off ratio of every pair and of the medians. ``--no-std-topics`` runs the
ordinary benchmark with them off.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
for pkg in ("fcdl_sim", "fcdl_model", "fcdl_planner"):
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / pkg))

TARGET_HZ = 30.0  # issue 17: closed loop over ROS with the default FCDL
TINY = {"feature_dim": 16, "head_dims": [16, 16], "vq_encode_dims": [32], "code_dim": 8,
        "codebook_size": 8, "vq_decode_dims": [16]}  # fmt: skip


def _checkpoint(tmp: Path, config: dict | None, name: str) -> Path:
    from fcdl_model import build_model
    from fcdl_model.checkpoint import save_checkpoint
    from fcdl_sim.chemical import chemical_spec

    model = build_model("fcdl", chemical_spec(), config=config, seed=0)
    return save_checkpoint(tmp / f"{name}.pt", model)


def in_process_rate(
    ckpt: Path, episodes: int, dedup: bool = False, threads: int = 1, memo: bool = True
) -> dict:
    import torch
    from fcdl_model.checkpoint import load_checkpoint
    from fcdl_planner.cem import CEMConfig
    from fcdl_planner.cem_node import run_in_process
    from fcdl_sim.ros.sim_core import SimConfig

    torch.set_num_threads(threads)
    model, _ = load_checkpoint(ckpt)
    if not memo:
        model.rollout_memo = None
    run_in_process(SimConfig(), model, CEMConfig(dedup=dedup), seed=0, episodes=1)  # warm-up
    t0 = time.perf_counter()
    returns = run_in_process(SimConfig(seed=1), model, CEMConfig(dedup=dedup), 0, episodes)
    dt = time.perf_counter() - t0
    return {"steps": 25 * episodes, "seconds": round(dt, 3), "hz": round(25 * episodes / dt, 2),
            "returns": returns}  # fmt: skip


def start_graph(
    ckpt: Path,
    episodes: int,
    tmp: Path,
    env: dict,
    dedup: bool = False,
    threads: int = 1,
    memo: bool = True,
    std_topics: bool = True,
    tag: str = "",
    hold_sim: bool = False,
) -> tuple:
    """Start recorder, model_node, cem_node and sim_node; ``(graph, sim process, bag)``.

    ``hold_sim``: wait until the other three are up and return ``(graph, start, bag)``
    instead, ``start()`` starting the simulator (so that two graphs can start together)."""
    from fcdl_sim.ros.topics import CUSTOM_TOPICS
    from fcdl_sim.tools.launch_graph import Graph

    off = {} if std_topics else {"diagnostics_period": "0.0"}
    # a fresh bag directory per run (the recorder refuses a non-empty one)
    mcap = tmp / f"{ckpt.stem}{tag}_{time.strftime('%H%M%S')}_{time.perf_counter_ns()}"
    g = Graph(log_dir=tmp / f"{ckpt.stem}{tag}_logs", env=env)
    try:
        topics = {} if std_topics else {"topics": "[" + ",".join(CUSTOM_TOPICS) + "]"}
        g.start("recorder", {"output": str(mcap), **topics, **off})
        g.start("model_node", {"checkpoint": str(ckpt), "min_lcg_subscribers": "1",
                               "torch_threads": str(threads),
                               "rollout_memo": "true" if memo else "false",
                               "publish_lcg_image": "true" if std_topics else "false",
                               **off})  # fmt: skip
        g.start("cem_node", {"min_subscribers": "3", "dedup": "true" if dedup else "false",
                             **off})  # fmt: skip

        def start():  # noqa: ANN202
            return g.start("sim_node", {"max_episodes": str(episodes), "min_subscribers": "3",
                                        "seed": "1", **off})  # fmt: skip

        if not hold_sim:
            return g, start(), mcap
        ready = {"recorder": "recording", "model_node": "loaded", "cem_node": "CEM H="}
        deadline = time.monotonic() + 120
        while not all(word in g.log_text(n) for n, word in ready.items()):
            if time.monotonic() > deadline or any(p.poll() is not None for p in g.procs.values()):
                raise RuntimeError(f"the graph did not come up: {g.log_dir}")
            time.sleep(0.1)
    except BaseException:
        g.stop_all()
        raise
    return g, start, mcap


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a running process (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# the exit lines of cem_node and model_node (their ``close``): where a closed-loop step goes
_CEM_EXIT = re.compile(r"\[cem_node\] published (\d+) actions; ([\d.]+) ms per plan, (\d+) "
                       r"/rollout calls, ([\d.]+) ms per call")  # fmt: skip
_MODEL_EXIT = re.compile(r"\[model_node\] served .*?\(([\d.]+) ms per /rollout in the callback"
                         r"(?:, (\d+)/(\d+) rows from the memo)?")  # fmt: skip


def exit_breakdown(cem_log: str, model_log: str) -> dict:
    """Per plan and per ``/rollout`` call, from the last exit lines of the two nodes' logs:
    plan time in cem_node, the call's round trip there, the time inside model_node's
    callback, and the rows the roll-out memo supplied. Empty where a line is missing."""
    out: dict = {}
    cem = _CEM_EXIT.findall(cem_log)
    if cem:
        plans, plan_ms, calls, call_ms = cem[-1]
        out.update(plans=int(plans), plan_ms=float(plan_ms), rollout_calls=int(calls),
                   rollout_round_trip_ms=float(call_ms))  # fmt: skip
    model = _MODEL_EXIT.findall(model_log)
    if model:
        callback_ms, hits, rows = model[-1]
        out["rollout_callback_ms"] = float(callback_ms)
        if rows:
            out["memo_rows"] = {"reused": int(hits), "needed": int(rows)}
    return out


def graph_rate(g, sim, mcap: Path, episodes: int, cpu0: dict | None = None) -> dict:  # noqa: ANN001
    """Wait for the simulator, stop the graph, and read the loop's rate from the bag.

    ``cpu0``: CPU seconds of model_node, cem_node and recorder when the simulator started;
    then their CPU time over the run (until the simulator ended) is reported too."""
    from fcdl_sim.ros.mcap_io import iter_decoded

    cpu: dict[str, float] = {}
    try:
        sim.wait(timeout=600)
        for name, t0 in (cpu0 or {}).items():
            cpu[name] = cpu_seconds(g.procs[name].pid) - t0
    finally:
        g.stop_all(["sim_node", "cem_node", "model_node", "recorder"])
    states = [(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, int(m.step))
              for t, m in iter_decoded(mcap, topics=["/state"])]  # fmt: skip
    steps = len(states) - episodes  # transitions (reset states are not steps)
    dt = states[-1][0] - states[0][0]
    recorded = sorted({t for t, _ in iter_decoded(mcap)})
    breakdown = exit_breakdown(g.log_text("cem_node"), g.log_text("model_node"))
    out = {"steps": steps, "seconds": round(dt, 3), "hz": round(steps / dt, 2),
           "recorded_topics": recorded, "states": states, "breakdown": breakdown}  # fmt: skip
    if cpu:
        out["cpu_ms_per_step"] = {n: round(1e3 * c / steps, 3) for n, c in cpu.items()}
        out["cpu_ms_per_step"]["total"] = round(1e3 * sum(cpu.values()) / steps, 3)
    return out


def ros_rate(ckpt: Path, episodes: int, tmp: Path, env: dict, dedup: bool = False,
             threads: int = 1, memo: bool = True, std_topics: bool = True) -> dict:  # fmt: skip
    """Steps per second of one closed-loop run over ROS (from the recorded /state stamps)."""
    out = graph_rate(*start_graph(ckpt, episodes, tmp, env, dedup, threads, memo, std_topics),
                     episodes)  # fmt: skip
    out.pop("states")
    return out


def _cpu_now(g) -> dict[str, float]:  # noqa: ANN001
    """CPU seconds so far of the graph's model_node, cem_node and recorder."""
    return {n: cpu_seconds(g.procs[n].pid) for n in ("model_node", "cem_node", "recorder")}


def window_rate(states: list[tuple[float, int]], t0: float, t1: float) -> float:
    """Steps per second among the states stamped in ``[t0, t1]`` (resets are no steps)."""
    inside = [(t, k) for t, k in states if t0 <= t <= t1]
    steps = sum(1 for _, k in inside[1:] if k > 0)
    return steps / (inside[-1][0] - inside[0][0]) if len(inside) > 1 else float("nan")


def rollout_latency(ckpt: Path, calls: int, tmp: Path, env: dict, memo: bool = True) -> dict:
    import rclpy
    import torch
    from fcdl_model.checkpoint import load_checkpoint
    from fcdl_model.ros import serve
    from fcdl_msgs.srv import Rollout
    from fcdl_sim.ros.convert import as_array
    from fcdl_sim.ros.node_utils import wait_future
    from fcdl_sim.tools.launch_graph import Graph
    from rclpy.executors import SingleThreadedExecutor

    rng = np.random.default_rng(0)
    state = np.eye(5, dtype=np.float32)[rng.integers(0, 5, 10)].ravel()
    batches = [np.eye(50, dtype=np.float32)[rng.integers(0, 50, (64, 3))] for _ in range(calls)]

    torch.set_num_threads(1)
    model, _ = load_checkpoint(ckpt)
    if not memo:
        model.rollout_memo = None
    spec = model.spec
    local = []
    for a in batches:
        t0 = time.perf_counter()
        serve.rollout(model, *serve.parse_rollout(spec, 64, 3, state, a.ravel()))
        local.append(time.perf_counter() - t0)

    g = Graph(log_dir=tmp / "latency_logs", env=env)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    node = rclpy.create_node("bench_rollout", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    remote = []
    try:
        g.start("model_node", {"checkpoint": str(ckpt),
                               "rollout_memo": "true" if memo else "false"})  # fmt: skip
        cli = node.create_client(Rollout, "/rollout")
        deadline = time.monotonic() + 60
        while not cli.service_is_ready() and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        for i, a in enumerate([batches[0]] * 5 + batches):
            req = Rollout.Request()
            req.batch_size, req.horizon = 64, 3
            req.states = as_array(state)
            req.actions = as_array(a.ravel())
            t0 = time.perf_counter()
            fut = cli.call_async(req)
            wait_future(ex, fut, 10.0)
            if i >= 5:  # the first calls warm up the connection
                remote.append(time.perf_counter() - t0)
            assert fut.result().success
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        g.stop_all()

    def stats(xs: list[float]) -> dict:
        ms = np.asarray(xs) * 1e3
        p50, p90 = float(np.median(ms)), float(np.percentile(ms, 90))
        return {"median": round(p50, 3), "p90": round(p90, 3), "n": len(xs)}

    out = {"service": stats(remote), "in_process": stats(local)}
    out["overhead_median_ms"] = round(out["service"]["median"] - out["in_process"]["median"], 3)
    return out


def _median_run(runs: list[dict]) -> dict:
    """The run with the median rate, plus every run's rate and the best one."""
    order = sorted(runs, key=lambda r: r["hz"])
    out = dict(order[len(order) // 2])
    out["hz_all"] = [r["hz"] for r in runs]
    out["hz_best"] = order[-1]["hz"]
    return out


def compare_std_topics(models: list[tuple[str, Path]], args: argparse.Namespace, tmp: Path,
                       env: dict, env2: dict | None = None) -> dict:  # fmt: skip
    """Closed-loop rate over ROS with the standard topics on and off.

    Sequential (``env2`` None): on and off alternate, the first of a pair alternating too.
    Concurrent (``env2``: a second ROS domain): both graphs of a pair run at the same time,
    so both see the same machine load; their rates are compared over the time both ran
    (``overlap_hz``)."""
    out: dict = {}
    opts = (args.dedup, args.threads, not args.no_memo)
    for name, ckpt in models:
        runs: dict[str, list[dict]] = {"on": [], "off": []}
        for rep in range(args.repeats):
            order = ("on", "off") if rep % 2 == 0 else ("off", "on")  # no fixed first
            print(f"[bench_ros] {name}: standard topics {order[0]}, then {order[1]} "
                  f"({rep + 1}/{args.repeats}{', concurrent' if env2 else ''})",
                  flush=True)  # fmt: skip
            if env2 is None:
                for variant in order:
                    on = variant == "on"
                    g, start, bag = start_graph(ckpt, args.episodes, tmp, env, *opts,
                                                std_topics=on, hold_sim=True)  # fmt: skip
                    cpu0 = _cpu_now(g)
                    r = graph_rate(g, start(), bag, args.episodes, cpu0)
                    r.pop("states")
                    runs[variant].append(r)
                continue
            envs = {order[0]: env, order[1]: env2}
            held = {v: start_graph(ckpt, args.episodes, tmp, envs[v], *opts,
                                   std_topics=v == "on", tag=f"_{v}", hold_sim=True)
                    for v in order}  # fmt: skip
            cpu0 = {v: _cpu_now(held[v][0]) for v in order}
            sims = {v: held[v][1]() for v in order}  # both simulators start together
            got = {v: graph_rate(held[v][0], sims[v], held[v][2], args.episodes, cpu0[v])
                   for v in order}  # fmt: skip
            t0 = max(r["states"][0][0] for r in got.values())
            t1 = min(r["states"][-1][0] for r in got.values())
            for v, r in got.items():
                r["overlap_hz"] = round(window_rate(r.pop("states"), t0, t1), 2)
                r["overlap_seconds"] = round(t1 - t0, 3)
                runs[v].append(r)
        key = "overlap_hz" if env2 is not None else "hz"
        for r in runs["on"] + runs["off"]:
            r.pop("states", None)
        pairs = [round(a[key] / b[key], 3) for a, b in zip(runs["on"], runs["off"])]
        med = {v: float(np.median([r[key] for r in runs[v]])) for v in runs}
        cpu = {v: float(np.median([r["cpu_ms_per_step"]["total"] for r in runs[v]]))
               for v in runs}  # fmt: skip
        out[name] = {
            "cpu_ms_per_step_median": {v: round(c, 3) for v, c in cpu.items()},
            "cpu_on_over_off": round(cpu["on"] / cpu["off"], 3),
            "rate": key, "on_hz": [r[key] for r in runs["on"]],
            "off_hz": [r[key] for r in runs["off"]],
            "on_median_hz": round(med["on"], 2), "off_median_hz": round(med["off"], 2),
            "on_over_off": round(med["on"] / med["off"], 3),
            "pair_ratios": pairs, "pair_ratio_median": float(np.median(pairs)),
            "pair_ratio_geomean": round(float(np.exp(np.mean(np.log(pairs)))), 3),
            "runs": runs,
        }  # fmt: skip
        print(f"[bench_ros] {name}: on {med['on']:.2f} Hz, off {med['off']:.2f} Hz ({key}), "
              f"ratio {out[name]['on_over_off']} (pairs {pairs}); CPU ms per step "
              f"{out[name]['cpu_ms_per_step_median']}", flush=True)  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3, help="closed-loop runs per setting")
    ap.add_argument("--out", default="",
                    help="results file (default: benchmarks/results/ros.json, with "
                    "--compare-std-topics ros_std_topics.json)")  # fmt: skip
    ap.add_argument(
        "--compare-std-topics",
        action="store_true",
        help="time the closed loop over ROS with the standard topics on and off",
    )
    ap.add_argument(
        "--concurrent",
        action="store_true",
        help="with --compare-std-topics: run each on/off pair at the same time on two ROS "
        "domains (both see the same machine load)",
    )
    ap.add_argument(
        "--no-std-topics",
        action="store_true",
        help="run with the standard topics (/lcg/image, /diagnostics) off",
    )
    ap.add_argument(
        "--dedup",
        action="store_true",
        help="CEM with the planner memo (unique rows, one /rollout call per horizon step)",
    )
    ap.add_argument(
        "--trained",
        metavar="CKPT",
        help="also time a trained Chemical model (e.g. the demo's runs/demo/model.pt): the "
        "memo's reuse depends on the predictions",
    )
    ap.add_argument(
        "--no-memo",
        action="store_true",
        help="turn the model's roll-out memo off (model_node rollout_memo:=false)",
    )
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of the model (model_node's torch_threads; in-process the same)",
    )
    ap.add_argument(
        "--work-dir",
        default=str(ROOT / "runs" / "bench_ros"),
        help="checkpoints, MCAP logs and process logs of the runs",
    )
    args = ap.parse_args(argv)
    import domain_coordinator
    from fcdl_model.runtime import keep_freed_memory

    memo = not args.no_memo
    results_dir = ROOT / "benchmarks" / "results"
    default_out = "ros_std_topics.json" if args.compare_std_topics else "ros.json"
    args.out = args.out or str(results_dir / default_out)
    keep_freed_memory()  # as in the nodes (model_node, cem_node), for the in-process numbers

    load0 = os.getloadavg()
    from reference import reference

    ref_before = reference()
    results: dict = {"closed_loop": {}}
    tmp = Path(args.work_dir)
    tmp.mkdir(parents=True, exist_ok=True)
    with domain_coordinator.domain_id() as did:
        env = dict(os.environ, ROS_DOMAIN_ID=str(did), ROS_LOG_DIR=str(tmp / "ros_log"))
        models = [(n, _checkpoint(tmp, cfg, n)) for n, cfg in (("fcdl_default", None),
                                                                ("fcdl_tiny", TINY))]  # fmt: skip
        if args.trained:
            models.append(("fcdl_trained", Path(args.trained)))
        if args.compare_std_topics:
            if not args.concurrent:
                results = {"std_topics": compare_std_topics(models, args, tmp, env)}
                return _write(results, args, load0, ref_before)
            with domain_coordinator.domain_id() as did2:
                env2 = dict(env, ROS_DOMAIN_ID=str(did2))
                results = {"std_topics": compare_std_topics(models, args, tmp, env, env2)}
            return _write(results, args, load0, ref_before)
        std = not args.no_std_topics
        for name, ckpt in models:
            inprocs, roses = [], []
            for rep in range(args.repeats):  # interleaved, so both see similar machine load
                print(f"[bench_ros] {name}: in-process, then over ROS ({rep + 1}/{args.repeats})",
                      flush=True)  # fmt: skip
                opts = (args.dedup, args.threads, memo)
                inprocs.append(in_process_rate(ckpt, args.episodes, *opts))
                roses.append(ros_rate(ckpt, args.episodes, tmp, env, *opts, std_topics=std))
            inproc, ros = _median_run(inprocs), _median_run(roses)
            results["closed_loop"][name] = {
                "ros": ros, "in_process": inproc,
                "ros_over_in_process": round(ros["hz"] / inproc["hz"], 3),
            }  # fmt: skip
            print(f"[bench_ros] {name}: ROS {ros['hz']} Hz, in-process {inproc['hz']} Hz",
                  flush=True)  # fmt: skip
        print("[bench_ros] /rollout latency ...", flush=True)
        results["rollout_latency_ms"] = {
            name: rollout_latency(tmp / f"{name}.pt", args.calls, tmp, env, memo)
            for name in ("fcdl_default", "fcdl_tiny")
        }
    results["target_hz"] = TARGET_HZ
    results["meets_target"] = {
        k: v["ros"]["hz"] >= TARGET_HZ for k, v in results["closed_loop"].items()
    }
    return _write(results, args, load0, ref_before, std_topics=std)


def _write(results: dict, args: argparse.Namespace, load0: tuple, ref_before: dict,
           std_topics: bool | None = None) -> int:  # fmt: skip
    """Add setup, machine and reference kernel to ``results``; write and print them."""
    from reference import reference

    memo = not args.no_memo
    results["setup"] = {
        "env": "chemical full_fork train",
        "cem": f"H=3 C=64 K=32 iters=5, dedup {'on' if args.dedup else 'off'}",
        "episodes": args.episodes, "repeats": args.repeats, "hz": "median of the repeats",
        "torch_threads": args.threads, "model": "untrained (speed only)",
        "rollout_memo": memo,
        "std_topics": std_topics if std_topics is not None else (
            "on and off, each pair at the same time on two ROS domains" if args.concurrent
            else "on and off, alternating"),
    }  # fmt: skip
    results["machine"] = {
        "cpus": os.cpu_count(), "python": platform.python_version(),
        "loadavg_before": [round(x, 2) for x in load0],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }  # fmt: skip
    results["reference_before"], results["reference_after"] = ref_before, reference()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
