"""Does SIGKILLing a reader stall its writer? The probe behind docs/ros.md, "Faults".

``python benchmarks/bench_reader_kill.py [--kills 25] [--mid-buffer] [--udp-only]`` (sourced env)
runs three processes on a private ROS_DOMAIN_ID:

* a *writer* node publishing a 200 kB ``std_msgs/String`` on ``/big`` every 20 ms and serving
  ``rcl_interfaces/GetParameters`` on ``/probe`` from the same single-threaded executor, so a
  publish that never returns leaves the service unanswered;
* a *client* calling ``/probe`` every 50 ms and logging each answer's latency;
* a *reader* subscribed to ``/big``, SIGKILLed ``--kills`` times (a new one each time): after
  ~2 s of receiving, or with ``--mid-buffer`` by gdb the moment a shared-memory buffer has been
  taken (``SharedMemChannelResource::Receive`` returned, the listener is processing it), which
  is when Fast DDS 2.14's recovery of the dead port can loop (eProsima/Fast-DDS#6485); with
  ``--udp-only`` gdb stops it after a UDP receive instead (the same debugger cost, no SHM).

``--udp-only`` runs all of them with ``fcdl_sim.ros.transport.UDP_ONLY_ENV`` (subnet discovery,
localhost as static peer, UDPv4 only: no shared memory). Writes
``benchmarks/results/reader_kill[_mid_buffer][_udp].json``: the kills done, the worst answer
latency, how many calls went unanswered for 5 s, the longest time without an answer, and
whether the writer still answered at the end (else a lasting stall), with the load average and
the reference kernel beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
UNANSWERED_S = 5.0
# gdb: when the transport's receive has returned a message, SIGKILL the reader (it dies
# mid-message: for shared memory, with the buffer still marked as being processed)
GDB_SCRIPT = """
import gdb, os, signal
PID = int(os.environ["READER_PID"])
class AfterReceive(gdb.FinishBreakpoint):
    def stop(self):
        os.kill(PID, signal.SIGKILL)
        return False
    def out_of_scope(self):
        pass
class OnReceive(gdb.Breakpoint):
    def stop(self):
        AfterReceive(gdb.newest_frame(), internal=True)
        return False
gdb.execute("set pagination off")
OnReceive(os.environ["RECEIVE_FN"])
gdb.execute("continue")
"""


def writer() -> None:
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node("kill_probe_writer")
    pub = node.create_publisher(String, "/big", 10)
    msg = String(data="x" * 200_000)
    node.create_timer(0.02, lambda: pub.publish(msg))
    node.create_service(GetParameters, "/probe", lambda req, resp: resp)
    rclpy.spin(node)


def client() -> None:
    import rclpy
    from rcl_interfaces.srv import GetParameters

    rclpy.init()
    node = rclpy.create_node("kill_probe_client")
    cli = node.create_client(GetParameters, "/probe")
    cli.wait_for_service()
    while rclpy.ok():
        t0 = time.monotonic()
        future = cli.call_async(GetParameters.Request())
        rclpy.spin_until_future_complete(node, future, timeout_sec=UNANSWERED_S)
        if future.done():
            print(f"answer {time.time():.3f} {time.monotonic() - t0:.4f}", flush=True)
        else:
            print(f"unanswered {time.time():.3f}", flush=True)
            cli.remove_pending_request(future)
        time.sleep(0.05)


def reader() -> None:
    import rclpy
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node(f"kill_probe_reader_{os.getpid()}")
    node.create_subscription(String, "/big", lambda m: print("got", flush=True), 10)
    rclpy.spin(node)


def spawn(role: str, env: dict[str, str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, "--role", role], env=env,
                            stdout=open(log, "w"), stderr=subprocess.STDOUT)  # fmt: skip


RECEIVE_FN = {
    False: "eprosima::fastdds::rtps::SharedMemChannelResource::Receive",
    True: "eprosima::fastdds::rtps::UDPChannelResource::Receive",  # --udp-only: the control
}


def kill_reader(env: dict[str, str], tmp: Path, receive_fn: str | None, i: int) -> bool:
    """Start a reader, let it receive, SIGKILL it (with ``receive_fn``: by gdb, when that
    function returns); True when it died of the kill."""
    log = tmp / f"reader{i}.log"
    proc = spawn("reader", env, log)
    deadline = time.monotonic() + 30
    while "got" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(2.0)
    if receive_fn:
        script = tmp / "kill.py"
        script.write_text(GDB_SCRIPT)
        with open(tmp / f"gdb{i}.log", "w") as out:
            gdb = ["timeout", "-s", "KILL", "30", "gdb", "-q", "-batch", "-p", str(proc.pid)]
            gdb_env = {**env, "READER_PID": str(proc.pid), "RECEIVE_FN": receive_fn}
            subprocess.run([*gdb, "-x", str(script)], env=gdb_env, cwd=tmp, stdout=out,
                           stderr=subprocess.STDOUT)  # fmt: skip
    if proc.poll() is None:
        proc.send_signal(signal.SIGKILL)
    return proc.wait(timeout=10) == -signal.SIGKILL


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=["writer", "client", "reader"], help=argparse.SUPPRESS)
    ap.add_argument("--kills", type=int, default=25)
    ap.add_argument(
        "--mid-buffer", action="store_true", help="kill via gdb just after a SHM receive"
    )
    ap.add_argument("--udp-only", action="store_true", help="no shared memory (UDP_ONLY_ENV)")
    ap.add_argument(
        "--settle", type=float, default=15.0, help="s to watch the writer after the last kill"
    )
    ap.add_argument("--domain-id", type=int, default=97)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    if args.role:
        {"writer": writer, "client": client, "reader": reader}[args.role]()
        return 0
    if args.mid_buffer and not shutil.which("gdb"):
        ap.error("--mid-buffer needs gdb")
    env = {**os.environ, "ROS_DOMAIN_ID": str(args.domain_id), "PYTHONUNBUFFERED": "1"}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if args.udp_only:
        from fcdl_sim.ros.transport import UDP_ONLY_ENV

        env.update(UDP_ONLY_ENV)
    from fcdl_model.runtime import reference_gflops

    gflops_start, load_start = reference_gflops(1), os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        procs = [spawn("writer", env, tmp / "writer.log")]
        time.sleep(2.0)
        procs.append(spawn("client", env, tmp / "client.log"))
        try:
            receive_fn = RECEIVE_FN[args.udp_only] if args.mid_buffer else None
            kills = sum(kill_reader(env, tmp, receive_fn, i) for i in range(args.kills))
            time.sleep(args.settle)
            end = time.time()
        finally:
            for p in procs:
                p.kill()
                p.wait()
        lines = (tmp / "client.log").read_text().split("\n")
    answers = [
        (float(t), float(dt))
        for _, t, dt in (ln.split() for ln in lines if ln.startswith("answer "))
    ]
    unanswered = sum(ln.startswith("unanswered ") for ln in lines)
    result = {
        "command": "python benchmarks/bench_reader_kill.py " + " ".join(sys.argv[1:]),
        "kills": kills,
        "mid_buffer": args.mid_buffer,
        "transport": "UDPv4 only"
        if args.udp_only
        else f"default ({env['ROS_AUTOMATIC_DISCOVERY_RANGE']})",
        "calls_answered": len(answers),
        "worst_latency_s": round(max((dt for _, dt in answers), default=float("nan")), 3),
        "longest_silence_s": round(max(np.diff([*(t for t, _ in answers), end])), 2),
        f"unanswered_{UNANSWERED_S:g}s": unanswered,
        "answered_in_last_5s": any(t > end - 5.0 for t, _ in answers),  # False: a lasting stall
        "machine": {
            "host": platform.node(),
            "cpus": os.cpu_count(),
            "load_avg_1min": [round(load_start, 2), round(os.getloadavg()[0], 2)],
            "reference_gflops_1thread": [round(gflops_start, 1), round(reference_gflops(1), 1)],
        },  # fmt: skip
        "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
    }
    name = (
        "reader_kill"
        + ("_mid_buffer" if args.mid_buffer else "")
        + ("_udp" if args.udp_only else "")
    )
    out = args.out or RESULTS / f"{name}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
