"""A real Ray cluster on this machine for tests, reachable on loopback only: every node runs in
one network namespace that has nothing but ``lo`` (made with ``unshare -n``, entered with
``nsenter``; needs root), so Ray, which replaces a loopback node address by the machine's
interface address when it has one, falls back to 127.0.0.1 and no traffic leaves loopback.
A head and worker nodes, each `ray start` in a session of its own (so every process of a
node, its workers included, is found by session id and ended by pid), and a random auth
token per cluster. Commands that talk to the cluster run with ``prefix`` in front."""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

RAY = str(Path(os.environ.get("VIRTUAL_ENV", "")) / "bin" / "ray")
OBJECT_STORE = str(80 * 2**20)


def session_pids(sid: int) -> list[int]:
    """Live (non-zombie) processes of session ``sid``."""
    pids = []
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            stat = Path(f"/proc/{name}/stat").read_text()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        if fields[0] != "Z" and int(fields[3]) == sid:
            pids.append(int(name))
    return pids


def kill_session(sid: int, timeout: float = 10.0) -> None:
    """SIGKILL every process of session ``sid`` and wait until none is left."""
    deadline = time.monotonic() + timeout
    while True:
        pids = session_pids(sid)
        if not pids:
            return
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if time.monotonic() > deadline:
            raise RuntimeError(f"processes of session {sid} survive SIGKILL: {pids}")
        time.sleep(0.1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class LocalCluster:
    """``ray start --head`` plus ``add_node()`` worker nodes; ``close()`` ends them all."""

    def __init__(self, num_cpus: int = 1) -> None:
        self.tmp = Path(tempfile.mkdtemp(prefix="fcdl-ray-", dir="/tmp"))  # short socket paths
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = {
            **os.environ,
            "RAY_AUTH_TOKEN": secrets.token_hex(32),
            "RAY_USAGE_STATS_ENABLED": "0",
            # the head declares a node dead ~1.5 s after it stops answering (default ~15 s)
            "RAY_health_check_period_ms": "500",
            "RAY_health_check_timeout_ms": "500",
            "RAY_health_check_failure_threshold": "3",
        }
        self.sessions: list[int] = []
        self.prefix = self._loopback_namespace()
        head = ["--head", "--port", str(self.port), "--include-dashboard=false"]
        self.head = self._start(head, num_cpus)

    def _loopback_namespace(self) -> list[str]:
        """Start a process holding a new network namespace with only ``lo`` (up); returns
        the command prefix that runs a program inside it."""
        holder = subprocess.Popen(
            ["unshare", "-n", "sh", "-c", "ip link set lo up && exec sleep infinity"],
            start_new_session=True,
        )
        self.sessions.append(holder.pid)
        prefix = ["nsenter", f"--net=/proc/{holder.pid}/ns/net", "--"]
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            links = subprocess.run(
                [*prefix, "ip", "-o", "link"], capture_output=True, text=True
            ).stdout  # fmt: skip
            if holder.poll() is None and links.count(": ") == 2 and "LOOPBACK,UP" in links:
                return prefix  # one link only (lo), and it is up
            time.sleep(0.05)
        raise RuntimeError("could not make a loopback-only network namespace (unshare -n)")

    def addresses(self) -> set[str]:
        """The IP addresses named on the command lines of the cluster's processes."""
        found = set()
        for sid in self.sessions:
            for pid in session_pids(sid):
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
                except OSError:
                    continue
                for arg in cmd:
                    key, _, value = arg.partition("=")
                    if key in ("--node-ip-address", "--node_ip_address"):
                        found.add(value)
                    elif key == "--gcs-address":
                        found.add(value.rsplit(":", 1)[0])
        return found

    def _start(self, args: list[str], num_cpus: int) -> int:
        cmd = [
            *self.prefix, RAY, "start", *args, "--temp-dir", str(self.tmp),
            "--num-cpus", str(num_cpus), "--node-ip-address", "127.0.0.1",
            "--object-store-memory", OBJECT_STORE, "--disable-usage-stats",
        ]  # fmt: skip
        proc = subprocess.Popen(
            cmd, env=self.env, start_new_session=True, cwd=self.tmp,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        self.sessions.append(proc.pid)  # the session id is the pid of its leader
        out, _ = proc.communicate(timeout=120)
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed:\n{out[-3000:]}")
        return proc.pid

    def add_node(self, num_cpus: int = 1) -> int:
        """Start a worker node joining the head; returns its session id."""
        return self._start(["--address", self.address], num_cpus)

    def kill_node(self, sid: int) -> None:
        """Kill every process of the node started as session ``sid`` (raylet and workers)."""
        kill_session(sid)

    def close(self) -> None:
        for sid in reversed(self.sessions):
            kill_session(sid)
        shutil.rmtree(self.tmp, ignore_errors=True)
