"""Helpers of the node-graph tests: isolated ROS environments, node processes, in-test rclpy
nodes, tiny checkpoints. Every process is started by :class:`Graph` and always killed in the
fixtures' teardown."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
INSTALL = ROOT / "ros_ws" / "install"

#: Small FCDL configuration: a checkpoint of a few hundred KB at most.
TINY_FCDL = {
    "feature_dim": 16,
    "head_dims": [16, 16],
    "vq_encode_dims": [32],
    "code_dim": 8,
    "codebook_size": 8,
    "vq_decode_dims": [16],
}


def require_workspace() -> None:
    """Skip when the colcon workspace is not built or not sourced (``source scripts/env.sh``)."""
    if not (INSTALL / "fcdl_sim" / "lib" / "fcdl_sim" / "sim_node").exists():
        pytest.skip("ros_ws is not built: run `bash scripts/setup.sh`")
    try:
        import fcdl_msgs.msg  # noqa: F401
    except ImportError:
        pytest.skip("workspace not sourced: run `source scripts/env.sh`")


@contextlib.contextmanager
def ros_environment(log_dir: Path) -> Iterator[dict[str, str]]:
    """A host-unique ROS_DOMAIN_ID (domain_coordinator) and ROS_LOG_DIR for one test."""
    import domain_coordinator

    with domain_coordinator.domain_id() as did:
        env = dict(os.environ)
        env["ROS_DOMAIN_ID"] = str(did)
        env["ROS_LOG_DIR"] = str(log_dir)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env["PYTHONUNBUFFERED"] = "1"
        log_dir.mkdir(parents=True, exist_ok=True)
        yield env


def wait_for(pred: Callable[[], bool], timeout: float, what: str, poll: float = 0.05) -> None:
    """Poll ``pred`` until it holds; fail the test naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(poll)


class InTestNode:
    """An rclpy node of the test process on the test's domain (own context)."""

    def __init__(self, domain_id: int, name: str = "test_probe") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                pytest.fail(f"timed out after {timeout} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.01)

    def call(self, client, request, timeout: float = 10.0):
        future = client.call_async(request)
        self.spin_until(future.done, timeout, f"a response of {client.srv_name}")
        return future.result()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.node.destroy_node()
        with contextlib.suppress(Exception):
            self.rclpy.shutdown(context=self.context)


def save_tiny_checkpoint(path: Path, seed: int = 0, updates: int = 300) -> Path:
    """A tiny-trained FCDL Chemical (full-fork) checkpoint: ``updates`` Adam steps on
    random-policy transitions of mechanism seed 0."""
    import torch
    from fcdl_model import build_model
    from fcdl_model.base import SequenceBatch
    from fcdl_model.checkpoint import save_checkpoint
    from fcdl_sim.chemical import ChemicalVecEnv, chemical_spec

    torch.set_num_threads(1)
    spec = chemical_spec()
    model = build_model("fcdl", spec, config=dict(TINY_FCDL), seed=seed)
    env = ChemicalVecEnv(16, rule="full_fork", task="train", mechanism_seed=0)
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    S, A, S2 = [], [], []
    for _ in range(25):
        act = rng.integers(0, 50, size=16)
        nxt, *_ = env.step(act)
        S.append(obs["state"].reshape(16, -1))
        A.append(np.eye(50, dtype=np.float32)[act])
        S2.append(nxt["state"].reshape(16, -1))
        obs = nxt
    S, A, S2 = (torch.from_numpy(np.concatenate(x).astype(np.float32)) for x in (S, A, S2))
    opt = model.make_optimizer()
    gen = torch.Generator().manual_seed(seed)
    for _ in range(updates):
        idx = torch.randint(0, S.shape[0], (64,), generator=gen)
        model.train_step(SequenceBatch(S[idx], A[idx, None], S2[idx, None]), opt)
    model.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model)
    return path


def load_model(path: Path):
    from fcdl_model.checkpoint import load_checkpoint

    model = load_checkpoint(path, device="cpu")
    return model[0] if isinstance(model, tuple) else model


def node_command(name: str, params: dict[str, object]) -> list[str]:
    """Installed executable of a node, its package YAML and ``-p`` overrides."""
    sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "fcdl_sim"))
    from fcdl_sim.tools.launch_graph import node_command as cmd

    return cmd(name, {k: _param(v) for k, v in params.items()})


def _param(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_param(x) for x in v) + "]"
    if isinstance(v, str):
        return v if v else "''"
    return str(v)


class Graph:
    """Node processes of one test; :meth:`close` kills whatever is still running."""

    def __init__(self, env: dict[str, str], log_dir: Path) -> None:
        self.env, self.log_dir = env, log_dir
        self.procs: dict[str, subprocess.Popen] = {}
        self._nodes: set[str] = set()  # keys of our node executables (they dump on SIGUSR1)
        self._files: dict[str, object] = {}

    def start(self, key: str, params: dict[str, object] | None = None,
              cmd: list[str] | None = None) -> subprocess.Popen:  # fmt: skip
        node = key.split("#")[0]
        log = open(self.log_dir / f"{key}.log", "ab")  # noqa: SIM115 - closed in close()
        self._files[key] = log
        proc = subprocess.Popen(
            cmd or node_command(node, params or {}),
            stdout=log, stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
        )  # fmt: skip
        self.procs[key] = proc
        if cmd is None:
            self._nodes.add(key)
        return proc

    def log(self, key: str) -> str:
        path = self.log_dir / f"{key}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def wait_log(self, key: str, pattern: str, timeout: float) -> re.Match:
        found: list[re.Match] = []

        def check() -> bool:
            m = re.search(pattern, self.log(key))
            if m:
                found.append(m)
            elif self.procs[key].poll() is not None:
                pytest.fail(f"{key} exited ({self.procs[key].returncode}):\n{self.log(key)}")
            return bool(m)

        wait_for(check, timeout, f"{pattern!r} in the {key} log")
        return found[0]

    def stop(self, key: str, sig: int = signal.SIGINT, timeout: float = 15.0) -> int:
        """Signal one process and wait for it (SIGKILL after ``timeout``)."""
        proc = self.procs[key]
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(sig)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5)
        return proc.returncode

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=5)
        for f in self._files.values():
            f.close()

    def dump(self) -> str:
        """Each log's tail, after asking every live node for its threads' stacks (SIGUSR1)."""
        live = [p for k, p in self.procs.items() if k in self._nodes and p.poll() is None]
        for proc in live:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGUSR1)
        if live:
            time.sleep(1.0)
        return "\n".join(f"===== {k}\n{self.log(k)[-3000:]}" for k in self.procs)


def python() -> str:
    return sys.executable
