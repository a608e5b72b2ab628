"""Start the fcdl node graph as processes (no ``ros2 launch`` needed) and stop it cleanly.

``python -m fcdl_sim.tools.launch_graph --episodes 3 --checkpoint ckpt.pt --record runs/run``
starts recorder, model_node, cem_node and sim_node (in that order: the simulator publishes
its first state once all consumers subscribed), waits until the simulator has run its
episodes, then stops the others with SIGINT (the recorder last, so the MCAP holds every
message) and exits with 0 when every process exited cleanly. Ctrl-C / SIGTERM stop all.

Each node gets its package's ``config/<node>.yaml`` and then ``-p`` overrides
(``--sim seed=3 --model device=cpu --cem num_iters=3``; values as in ``--ros-args -p``).
Process output goes to ``<log-dir>/<node>.log``.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

NODES = {
    "recorder": ("fcdl_sim", "recorder", "recorder_node"),
    "model_node": ("fcdl_model", "model_node", "model_node"),
    "cem_node": ("fcdl_planner", "cem_node", "cem_node"),
    "sim_node": ("fcdl_sim", "sim_node", "sim_node"),
}


def executable(package: str, exe: str) -> Path:
    """``<prefix>/lib/<package>/<exe>`` of an installed package (ament index)."""
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix(package)) / "lib" / package / exe


def params_file(package: str, node: str) -> Path | None:
    """``share/<package>/config/<node>.yaml`` when it exists."""
    from ament_index_python.packages import get_package_share_directory

    path = Path(get_package_share_directory(package)) / "config" / f"{node}.yaml"
    return path if path.is_file() else None


def node_command(name: str, overrides: dict[str, str] | None = None) -> list[str]:
    """Command line of one node: executable, its YAML params file, ``-p`` overrides."""
    package, exe, node = NODES[name]
    cmd = [str(executable(package, exe)), "--ros-args"]
    pf = params_file(package, node)
    if pf is not None:
        cmd += ["--params-file", str(pf)]
    for key, value in (overrides or {}).items():
        cmd += ["-p", f"{key}:={value}"]
    return cmd


@dataclass
class Graph:
    """The running processes of a node graph."""

    log_dir: Path
    env: dict[str, str] = field(default_factory=lambda: dict(os.environ))
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    _logs: dict[str, object] = field(default_factory=dict)

    def start(self, name: str, overrides: dict[str, str] | None = None,
              cmd: list[str] | None = None) -> subprocess.Popen:  # fmt: skip
        """Start one node (in its own session so that signals reach only it)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "ab")  # noqa: SIM115 - closed in stop_all
        self._logs[name] = log
        proc = subprocess.Popen(
            cmd or node_command(name.split("#")[0], overrides),
            stdout=log,
            stderr=subprocess.STDOUT,
            env=self.env,
            start_new_session=True,
        )
        self.procs[name] = proc
        return proc

    def stop(self, name: str, timeout: float = 10.0, sig: int = signal.SIGINT) -> int | None:
        """Signal one node and wait; SIGKILL after ``timeout``. Returns its exit code."""
        proc = self.procs.get(name)
        if proc is None:
            return None
        if proc.poll() is None:
            try:
                proc.send_signal(sig)
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        log = self._logs.pop(name, None)
        if log is not None:
            log.close()
        return proc.returncode

    def stop_all(
        self, order: list[str] | None = None, timeout: float = 10.0
    ) -> dict[str, int | None]:
        """Stop every node (``order`` first, the rest after); exit codes by name."""
        names = list(order or []) + [n for n in self.procs if n not in (order or [])]
        return {n: self.stop(n, timeout) for n in names if n in self.procs}

    def log_text(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""


def _kv(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.removesuffix(":")  # accept the --ros-args spelling key:=value too
        if not sep or not key:
            raise SystemExit(f"launch_graph: expected key=value, got {item!r}")
        out[key] = value
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point: start the graph, wait for the simulator, stop everything."""
    ap = argparse.ArgumentParser(prog="launch_graph", description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3, help="sim max_episodes (0: forever)")
    ap.add_argument("--checkpoint", default="", help="model checkpoint (empty: untrained)")
    ap.add_argument("--record", default="",
                    help="bag directory to record to (empty: runs/record/<time>)")  # fmt: skip
    ap.add_argument("--no-record", action="store_true", help="do not start the recorder")
    ap.add_argument("--log-dir", default="", help="process logs (default: next to the MCAP)")
    ap.add_argument("--sim", nargs="*", metavar="K=V", help="sim_node parameter overrides")
    ap.add_argument("--model", nargs="*", metavar="K=V", help="model_node parameter overrides")
    ap.add_argument("--cem", nargs="*", metavar="K=V", help="cem_node parameter overrides")
    ap.add_argument("--timeout", type=float, default=0.0, help="give up after S s (0: never)")
    args = ap.parse_args(argv)

    stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
    record = Path(args.record or f"runs/record/{stamp}")
    log_dir = (
        Path(args.log_dir)
        if args.log_dir
        else record.with_suffix("").parent / f"{record.stem}_logs"
    )
    graph = Graph(log_dir=log_dir)
    stopping = {"flag": False}

    def on_signal(signum, _frame) -> None:
        stopping["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    sim = {"max_episodes": str(args.episodes), **_kv(args.sim)}
    model = _kv(args.model)
    if args.checkpoint:
        model["checkpoint"] = args.checkpoint
    consumers = 2
    if not args.no_record:
        graph.start("recorder", {"output": str(record)})
        consumers += 1
    sim.setdefault("min_subscribers", str(consumers))
    model.setdefault("min_lcg_subscribers", "0" if args.no_record else "1")
    cem = _kv(args.cem)
    cem.setdefault("min_subscribers", str(consumers))  # sim, model (+ recorder) on /action
    graph.start("model_node", model)
    graph.start("cem_node", cem)
    sim_proc = graph.start("sim_node", sim)
    print(f"[launch_graph] started {list(graph.procs)}; logs in {log_dir}", flush=True)
    t0 = time.monotonic()
    failed = None
    while not stopping["flag"]:
        if sim_proc.poll() is not None:
            break
        dead = [n for n, p in graph.procs.items() if p.poll() is not None]
        if dead:
            failed = dead
            break
        if args.timeout and time.monotonic() - t0 > args.timeout:
            failed = ["timeout"]
            break
        time.sleep(0.1)
    codes = graph.stop_all(["sim_node", "cem_node", "model_node", "recorder"])
    ok = not failed and all(c == 0 for c in codes.values())
    if failed:
        print(f"[launch_graph] stopped early: {failed}", file=sys.stderr)
    print(f"[launch_graph] exit codes {codes}", flush=True)
    if not args.no_record:
        print(f"[launch_graph] recorded {record}", flush=True)
    return 0 if ok or (stopping["flag"] and not failed) else 1


if __name__ == "__main__":
    raise SystemExit(main())
