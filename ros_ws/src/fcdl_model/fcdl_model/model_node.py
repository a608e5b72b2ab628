"""Model node: serves a dynamics model over ``/predict`` and ``/rollout`` and publishes the
event code and local causal graph of every observed state-action on ``/lcg`` (latched).

The model comes from ``checkpoint`` or, without one, is built untrained (``model``,
``model_seed``) for the spec received on ``/env_spec`` (``spec_source: env_spec``) or for the
env named by the parameters (``spec_source: params``). Malformed requests get
``success = false`` with a message naming the problem; malformed states/actions are logged
and dropped. Optional online learning (``online_learning``) takes gradient steps on the
observed transitions and writes periodic atomic checkpoints (``checkpoint_out``); it learns
only from transitions whose two states are clean encodings (exact one-hots, finite values):
a noisy-sensor reading is skipped and counted (``skipped_noisy`` in the exit line and in a
throttled log line), never trained on.

Robustness: a checkpoint whose spec differs from the live ``/env_spec`` stops the node with
exit code 2 naming ``checkpoint``; requests above ``max_request_rows`` sample-steps are
refused with the limit in the message (and the heap is trimmed after a large one); the
services' request queues hold ``service_queue_depth`` requests so a burst is answered in full.

Beside ``/lcg``: ``/lcg/image`` (``sensor_msgs/Image``, latched, same header as the ``/lcg``
message it shows; ``fcdl_sim.ros.lcg_image`` layout) with every ``/lcg`` message whose graph
differs from the one last shown, and
``/lcg/codes/image`` (latched) with the decoded graph of every code of a codebook model,
when the model is ready and again after online updates (``publish_lcg_image``);
``/diagnostics`` every ``diagnostics_period`` s (``DIAGNOSTIC_KEYS["model_node"]``). Their
errors are logged and counted and never stop serving.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import torch
from fcdl_msgs.msg import Action, EnvSpec, FactoredState, LocalCausalGraph
from fcdl_msgs.srv import Predict, Rollout
from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.convert import (
    MessageError,
    action_from_msg,
    as_array,
    is_clean_state,
    lcg_to_msg,
    spec_from_msg,
    state_from_msg,
)
from fcdl_sim.ros.diagnostics import DiagnosticsTimer
from fcdl_sim.ros.health import (
    DIAGNOSTICS_CHECK,
    DIAGNOSTICS_PERIOD,
    OK,
    WARN,
    Health,
    RateMeter,
    Window,
    histogram_text,
)
from fcdl_sim.ros.image_msgs import GraphImages, image_msg
from fcdl_sim.ros.lcg_image import render_mosaic
from fcdl_sim.ros.node_utils import FatalError, ParameterError, declare, run_node
from fcdl_sim.ros.topics import QosSpec
from fcdl_sim.spec import FactoredSpec
from rclpy.node import Node
from sensor_msgs.msg import Image

from fcdl_model import MODEL_NAMES
from fcdl_model.ros import serve

DEFAULTS = {
    "checkpoint": "",
    "model": "fcdl",
    "model_seed": 0,
    "spec_source": "env_spec",
    "env": "chemical",
    "task": "train",
    "device": "cpu",
    "torch_threads": 1,
    "publish_lcg": True,
    "publish_lcg_image": True,  # /lcg/image when the graph changes, /lcg/codes/image (latched)
    "rollout_memo": True,
    "online_learning": False,
    "batch_size": 32,
    "learning_rate": 1e-4,
    "train_every": 1,
    "warmup": 64,
    "buffer_size": 20000,
    "checkpoint_every": 0,
    "checkpoint_out": "",
    "queue_depth": 1000,
    "min_lcg_subscribers": 0,
    "max_request_rows": serve.MAX_ROWS,
    "service_queue_depth": 1000,
    "diagnostics_period": DIAGNOSTICS_PERIOD,  # seconds between /diagnostics (0: off)
}
CHECKS = {
    "model": (lambda v: v in MODEL_NAMES, f"one of {MODEL_NAMES}"),
    "spec_source": (lambda v: v in ("env_spec", "params"), "env_spec or params"),
    "env": (lambda v: v in ("chemical", "magnetic"), "chemical or magnetic"),
    "model_seed": (lambda v: v >= 0, ">= 0"),
    "task": (lambda v: v in ("train", "test", "test1", "test2", "test3"), "a task name"),
    "device": (lambda v: device_available(v), "an available torch device (cpu, cuda:0, ...)"),
    "torch_threads": (lambda v: v >= 0, ">= 0 (0: torch default)"),
    "batch_size": (lambda v: v >= 1, ">= 1"),
    "learning_rate": (lambda v: 0.0 < v < 1.0, "in (0, 1)"),
    "train_every": (lambda v: v >= 1, ">= 1"),
    "warmup": (lambda v: v >= 1, ">= 1"),
    "buffer_size": (lambda v: v >= 1, ">= 1"),
    "checkpoint_every": (lambda v: v >= 0, ">= 0 (0: never)"),
    "queue_depth": (lambda v: v >= 1, ">= 1"),
    "min_lcg_subscribers": (lambda v: v >= 0, ">= 0"),
    "max_request_rows": (lambda v: 1 <= v <= 1 << 16, "in [1, 65536] sample-steps"),
    "service_queue_depth": (lambda v: v >= 1, ">= 1"),
    "diagnostics_period": DIAGNOSTICS_CHECK,
}


def device_available(name: str) -> bool:
    """Whether ``name`` is a torch device this process can use (cuda: present and in range)."""
    dev = torch.device(name)
    if dev.type == "cpu":
        return True
    if dev.type == "cuda":
        return torch.cuda.is_available() and (dev.index or 0) < torch.cuda.device_count()
    if dev.type == "mps":
        return bool(torch.backends.mps.is_available())
    return False


def trim_heap() -> None:
    """Return freed heap memory to the system (glibc ``malloc_trim``; no-op elsewhere)."""
    import contextlib
    import ctypes
    import ctypes.util

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim(0)


def spec_for_env(env: str, task: str) -> FactoredSpec:
    """The factored spec of a named env (with its known global graph)."""
    if env == "chemical":
        from fcdl_sim.chemical import chemical_spec

        return chemical_spec(task)
    import fcdl_sim
    import gymnasium as gym

    e = gym.make(fcdl_sim.MAGNETIC_ID, task=task, disable_env_checker=True)
    try:
        return e.unwrapped.spec_factored
    finally:
        e.close()


def _check_writable(path: str) -> None:
    """``ParameterError`` naming ``checkpoint_out`` unless its folder can take a file."""
    target = Path(path)
    try:
        if target.is_dir():
            raise IsADirectoryError(f"{path!r} is a directory")
        target.parent.mkdir(parents=True, exist_ok=True)
        probe = target.parent / f".{target.name}.probe"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ParameterError(f"parameter 'checkpoint_out': cannot write {path!r}: {exc}") from None


def file_sha256(path: str) -> str:
    """Hex SHA-256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_save(model, path: Path) -> None:
    """Write a checkpoint (``fcdl_model.checkpoint.save_checkpoint`` writes atomically)."""
    from fcdl_model.checkpoint import save_checkpoint

    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model)


class ModelNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("model_node")
        p = declare(self, DEFAULTS, CHECKS)
        self.p = p
        if p["online_learning"] and not p["checkpoint_out"] and p["checkpoint_every"] > 0:
            raise ParameterError("parameter 'checkpoint_out': needed when checkpoint_every > 0")
        if p["online_learning"] and p["checkpoint_out"]:
            _check_writable(p["checkpoint_out"])
        if p["env"] == "chemical" and p["task"] == "test":
            raise ParameterError("parameter 'task': Chemical tasks are train, test1-3")
        if p["env"] == "magnetic" and p["task"] not in ("train", "test"):
            raise ParameterError("parameter 'task': Magnetic tasks are train and test")
        self.fatal: FatalError | None = None
        self.max_rows = int(p["max_request_rows"])
        self.skipped_noisy = 0  # transitions not learned from: a state was not clean
        self._trim_pending = False
        if p["torch_threads"] > 0:
            torch.set_num_threads(int(p["torch_threads"]))
        self.device = torch.device(p["device"])
        self.model = None
        self.spec: FactoredSpec | None = None
        self.codebook_size = 0
        self.histogram: np.ndarray | None = None
        self.states: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.actions: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.lcg_done: set[tuple[int, int]] = set()
        self.learned: set[tuple[int, int]] = set()
        self.published = 0
        self.requests = {"predict": 0, "rollout": 0, "rejected": 0}
        self.rollout_seconds = 0.0  # time inside the /rollout callback (parse, model, reply)
        self.inputs_dropped = 0  # malformed /state, /action, /env_spec messages
        self.image_errors = 0
        self.image_pubs: tuple | None = None  # (/lcg/image, /lcg/codes/image) publishers
        self.graph_images = GraphImages()  # each distinct graph rendered once
        self._image_graph: tuple | None = None  # the graph of the last /lcg/image queued
        self.checkpoint_sha256 = ""
        self._rollout_window = Window()
        self._lcg_rate, self._rollout_rate = RateMeter(), RateMeter()
        self._warned = (0, 0)  # (rejected, dropped) at the last diagnostics
        self._codes_image_updates = -1  # online updates when /lcg/codes/image was published
        self.rng = np.random.default_rng(int(p["model_seed"]))
        self.buffer: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.updates = 0
        self.optimizer = None
        self._early: list[tuple[str, object]] = []
        if p["checkpoint"]:
            self._load_checkpoint(p["checkpoint"])
        elif p["spec_source"] == "params":
            self._build(spec_for_env(p["env"], p["task"]))
        depth = QosSpec(depth=int(p["queue_depth"]))
        self.lcg_pub = self.create_publisher(LocalCausalGraph, "/lcg", fq.LATCHED)
        if p["publish_lcg_image"]:
            self.image_pubs = (
                self.create_publisher(Image, "/lcg/image", fq.topic_qos("/lcg/image")),
                self.create_publisher(Image, "/lcg/codes/image", fq.topic_qos("/lcg/codes/image")),
            )
        # (/lcg, /lcg/image or None) pairs waiting for the min_lcg_subscribers gate
        self._lcg_queue: list[tuple[LocalCausalGraph, Image | None]] = []
        self._flush_timer = (
            self.create_timer(0.05, self._flush_lcg) if int(p["min_lcg_subscribers"]) > 0 else None
        )
        self.create_subscription(EnvSpec, "/env_spec", self._on_spec, fq.LATCHED)
        self.create_subscription(FactoredState, "/state", self._on_state, fq.profile(depth))
        self.create_subscription(Action, "/action", self._on_action, fq.profile(depth))
        # a burst of requests waits in these queues (rclpy's default keeps only 10)
        srv_qos = fq.profile(QosSpec(depth=int(p["service_queue_depth"])))
        self.create_service(Predict, "/predict", self._on_predict, qos_profile=srv_qos)
        self.create_service(Rollout, "/rollout", self._on_rollout, qos_profile=srv_qos)
        self._lcg_started = False
        self.create_timer(0.5, self._maybe_trim)
        self.diagnostics = DiagnosticsTimer(
            self, "model_node", self.health, float(p["diagnostics_period"])
        )
        if self.image_pubs is not None:
            self._publish_code_graphs()
            if p["online_learning"]:  # the codes' graphs change with the weights
                self.create_timer(1.0, self._publish_code_graphs)
        if self.model is None:
            self.get_logger().info("waiting for /env_spec to build an untrained model")

    # ----------------------------------------------------------------- model
    def _load_checkpoint(self, path: str) -> None:
        try:
            from fcdl_model.checkpoint import load_checkpoint

            model = load_checkpoint(path, device=self.device)
        except (ImportError, OSError, ValueError, KeyError, RuntimeError) as exc:
            raise ParameterError(f"parameter 'checkpoint': cannot load {path!r}: {exc}") from None
        if isinstance(model, tuple):  # (model, extra) style
            model = model[0]
        self.checkpoint_sha256 = file_sha256(path)
        self._install(model)
        self.get_logger().info(f"loaded {model.name} checkpoint {path}")

    def _build(self, spec: FactoredSpec) -> None:
        from fcdl_model import build_model

        model = build_model(self.p["model"], spec, device=self.device, seed=self.p["model_seed"])
        self._install(model)
        self._publish_code_graphs()
        self.get_logger().info(f"built an untrained {self.p['model']} model for {spec.env}")

    def _install(self, model) -> None:
        model.eval()
        if not self.p["rollout_memo"]:
            model.rollout_memo = None
        self.model = model
        self.spec = model.spec
        self.codebook_size = (
            int(getattr(model.config, "codebook_size", 0)) if model.has_codes else 0
        )
        self.histogram = np.zeros(self.codebook_size, dtype=np.uint64)
        if self.p["online_learning"]:
            self.optimizer = torch.optim.Adam(
                model.parameters(), lr=float(self.p["learning_rate"])
            )

    def _on_spec(self, msg: EnvSpec) -> None:
        try:
            spec = spec_from_msg(msg)
        except MessageError as exc:
            self.inputs_dropped += 1
            self.get_logger().error(f"dropping malformed env spec: {exc}")
            return
        if self.model is None:
            self._build(spec)  # the message carries the global graph (Oracle needs it)
            early, self._early = self._early, []
            for kind, m in early:
                (self._on_state if kind == "state" else self._on_action)(m)
        elif self.spec is not None and self.spec.differences(spec):
            what = "checkpoint" if self.p["checkpoint"] else "spec_source"
            self.fatal = FatalError(
                f"parameter '{what}': the model's spec does not match the live /env_spec: "
                f"{'; '.join(self.spec.differences(spec))}"
            )

    # ----------------------------------------------------------------- services
    def _reject(self, response, text: str, size: int = 0):
        self.requests["rejected"] += 1
        if size > 1 << 20:  # a large request was deserialised: give its memory back after it
            self._trim_pending = True
        response.success = False
        response.message = text
        return response

    def _on_predict(self, request: Predict.Request, response: Predict.Response):
        if self.model is None or self.spec is None:
            return self._reject(response, "no model yet (waiting for /env_spec)")
        try:
            s, a = serve.parse_predict(self.spec, request.batch_size, request.states,
                                       request.actions, max_rows=self.max_rows)  # fmt: skip
            ans = serve.predict(self.model, s, a)
        except serve.RequestError as exc:
            return self._reject(response, str(exc), len(request.states) + len(request.actions))
        except (RuntimeError, ValueError) as exc:  # model-side failure: keep serving
            return self._reject(response, f"prediction failed: {exc}")
        self.requests["predict"] += 1
        response.success = True
        response.message = ""
        response.param_width = ans.param_width
        response.params = as_array(ans.params, np.float32)
        response.mode = as_array(ans.mode, np.float32)
        response.codes = as_array(ans.codes, np.int32)
        response.adjacency = ans.adjacency.tolist()
        return response

    def _on_rollout(self, request: Rollout.Request, response: Rollout.Response):
        if self.model is None or self.spec is None:
            return self._reject(response, "no model yet (waiting for /env_spec)")
        t0 = time.perf_counter()
        try:
            s, a = serve.parse_rollout(self.spec, request.batch_size, request.horizon,
                                       request.states, request.actions,
                                       max_rows=self.max_rows)  # fmt: skip
            ans = serve.rollout(self.model, s, a, return_graphs=bool(request.return_graphs))
        except serve.RequestError as exc:
            return self._reject(response, str(exc), len(request.states) + len(request.actions))
        except (RuntimeError, ValueError) as exc:
            return self._reject(response, f"rollout failed: {exc}")
        self.requests["rollout"] += 1
        response.success = True
        response.message = ""
        response.states = as_array(ans.states, np.float32)
        response.codes = as_array(ans.codes, np.int32)
        response.adjacency = ans.adjacency.tolist()
        spent = time.perf_counter() - t0
        self.rollout_seconds += spent
        self._rollout_window.add(spent)
        return response

    # ----------------------------------------------------------------- observations
    @staticmethod
    def _remember(store: OrderedDict, key, value, limit: int = 256) -> None:
        store[key] = value
        while len(store) > limit:
            store.popitem(last=False)

    def _on_state(self, msg: FactoredState) -> None:
        if self.spec is None:  # no model yet: keep the observations until /env_spec arrives
            self._early.append(("state", msg))
            del self._early[:-64]
            return
        try:
            rec = state_from_msg(msg, self.spec)
        except MessageError as exc:
            self.inputs_dropped += 1
            self.get_logger().error(f"dropping malformed state: {exc}")
            return
        key = (rec.episode, rec.step)
        self._remember(self.states, key, rec.state)
        self._maybe_lcg(key)
        self._maybe_learn((rec.episode, rec.step - 1))

    def _on_action(self, msg: Action) -> None:
        if self.spec is None:
            self._early.append(("action", msg))
            del self._early[:-64]
            return
        try:
            flat = action_from_msg(msg, self.spec)
        except MessageError as exc:
            self.inputs_dropped += 1
            self.get_logger().error(f"dropping malformed action: {exc}")
            return
        key = (int(msg.episode), int(msg.step))
        if key in self.actions:
            return  # a duplicate answer; the simulator ignores it too
        self._remember(self.actions, key, flat)
        self._maybe_lcg(key)
        self._maybe_learn(key)

    def _maybe_learn(self, key: tuple[int, int]) -> None:
        """Learn from (s_t, a_t, s_t+1) once all three arrived (in any order), once."""
        nxt = (key[0], key[1] + 1)
        if self.optimizer is None or key in self.learned:
            return
        if key in self.states and key in self.actions and nxt in self.states:
            self.learned.add(key)
            if len(self.learned) > 4096:
                self.learned = set(sorted(self.learned)[-1024:])
            s, s_next = self.states[key], self.states[nxt]
            if not (is_clean_state(self.spec, s) and is_clean_state(self.spec, s_next)):
                self.skipped_noisy += 1
                self.get_logger().info(
                    f"online learning: skipped {self.skipped_noisy} transitions with a "
                    "corrupted (noisy-sensor) state",
                    throttle_duration_sec=5.0,
                )
                return
            self._learn(s, self.actions[key], s_next)

    def _maybe_lcg(self, key: tuple[int, int]) -> None:
        if not self.p["publish_lcg"] or key in self.lcg_done:
            return
        if key not in self.states or key not in self.actions or self.model is None:
            return
        self.lcg_done.add(key)
        if len(self.lcg_done) > 4096:
            self.lcg_done = set(sorted(self.lcg_done)[-1024:])
        s = torch.from_numpy(self.states[key][None]).to(self.device)
        a = torch.from_numpy(self.actions[key][None]).to(self.device)
        codes, adj = self.model.local_graph(s, a)
        code = int(codes[0]) if codes is not None else -1
        if 0 <= code < self.codebook_size and self.histogram is not None:
            self.histogram[code] += 1
        msg = lcg_to_msg(
            self.spec,
            key[0],
            key[1],
            self.model.name,
            code,
            self.codebook_size,
            adj[0].cpu().numpy(),
            code_histogram=self.histogram if self.codebook_size else None,
        )
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "model"
        self._lcg_queue.append((msg, self._graph_image(adj[0].cpu().numpy(), msg)))
        self._flush_lcg()

    def _graph_image(self, adjacency: np.ndarray, lcg: LocalCausalGraph) -> Image | None:
        """The ``/lcg/image`` of one graph, with the header of its ``/lcg`` message; None
        when the graph is the one last shown (the topic is latched: a viewer keeps showing
        it, and an unchanged image would cost every reader a message per step)."""
        if self.image_pubs is None:
            return None
        graph = np.asarray(adjacency).astype(bool)
        key = graph.shape, graph.tobytes()
        if key == self._image_graph:
            return None
        try:
            img = self.graph_images.message(adjacency)
        except (ValueError, TypeError) as exc:  # a viewer topic must never stop /lcg
            self.image_errors += 1
            self.get_logger().error(f"/lcg/image not built: {exc}", throttle_duration_sec=10.0)
            return None
        img.header = lcg.header
        self._image_graph = key
        return img

    def _publish_code_graphs(self) -> None:
        """``/lcg/codes/image``: the decoded graph of every code (codebook models only),
        published when the model is ready and again when online updates changed it."""
        if self.image_pubs is None or self.model is None or self.codebook_size < 1:
            return
        if self.updates == self._codes_image_updates:
            return
        try:
            from fcdl_model.metrics import code_graphs

            graphs = code_graphs(self.model)
            if graphs is None:
                return
            img = image_msg(render_mosaic(graphs))
        except (ValueError, TypeError, RuntimeError) as exc:
            self.image_errors += 1
            self.get_logger().error(
                f"/lcg/codes/image not built: {exc}", throttle_duration_sec=10.0
            )
            return
        img.header.stamp = self.get_clock().now().to_msg()
        img.header.frame_id = "model"
        self.image_pubs[1].publish(img)
        self._codes_image_updates = self.updates

    def _flush_lcg(self) -> None:
        """Publish queued LCGs once ``min_lcg_subscribers`` readers matched (the recorder).

        The gate holds only the start: a reader that leaves later never stops ``/lcg``."""
        if not self._lcg_started:
            if self.lcg_pub.get_subscription_count() < int(self.p["min_lcg_subscribers"]):
                return
            self._lcg_started = True
        while self._lcg_queue:
            lcg, image = self._lcg_queue.pop(0)
            self.lcg_pub.publish(lcg)
            self.published += 1
            if image is not None and self.image_pubs is not None:
                self.image_pubs[0].publish(image)
        if self._flush_timer is not None:  # readers are there: no more polling
            self._flush_timer.cancel()
            self._flush_timer = None

    def _maybe_trim(self) -> None:
        if self._trim_pending:  # runs after the callback: the request has been released
            self._trim_pending = False
            trim_heap()

    # ----------------------------------------------------------------- online learning
    def _learn(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        from fcdl_model.base import SequenceBatch

        self.buffer.append((s, a, s_next))
        if len(self.buffer) > int(self.p["buffer_size"]):
            self.buffer.pop(0)
        n = len(self.buffer)
        if n < int(self.p["warmup"]) or n % int(self.p["train_every"]):
            return
        idx = self.rng.integers(0, n, size=min(int(self.p["batch_size"]), n))
        S = torch.from_numpy(np.stack([self.buffer[i][0] for i in idx])).to(self.device)
        A = torch.from_numpy(np.stack([self.buffer[i][1] for i in idx])).to(self.device)
        S2 = torch.from_numpy(np.stack([self.buffer[i][2] for i in idx])).to(self.device)
        self.model.train_step(SequenceBatch(S, A[:, None], S2[:, None]), self.optimizer)
        self.model.eval()
        self.updates += 1
        every = int(self.p["checkpoint_every"])
        if every and self.updates % every == 0:
            atomic_save(self.model, Path(self.p["checkpoint_out"]))
            self.get_logger().info(f"checkpoint after {self.updates} updates")

    def health(self) -> Health:
        """The values of ``/diagnostics`` (``DIAGNOSTIC_KEYS["model_node"]``)."""
        memo = getattr(self.model, "rollout_memo", None)
        seen = memo.hits + memo.misses if memo is not None else 0
        _n, mean_s, max_s = self._rollout_window.take()
        hist = self.histogram if self.histogram is not None else np.zeros(0, np.uint64)
        rejected, dropped = self.requests["rejected"], self.inputs_dropped
        fresh = (rejected - self._warned[0], dropped - self._warned[1])
        self._warned = (rejected, dropped)
        if self.model is None:
            level, text = OK, "waiting for /env_spec to build the model"
        elif any(fresh):
            level, text = WARN, f"rejected {fresh[0]} request(s), dropped {fresh[1]} input(s)"
        else:
            level, text = OK, f"serving {self.model.name}"
        return Health(level, text, {
            "model": self.model.name if self.model is not None else "",
            "checkpoint": self.p["checkpoint"],
            "checkpoint_sha256": self.checkpoint_sha256,
            "codebook_size": self.codebook_size,
            "codes_used": int(np.count_nonzero(hist)),
            "code_histogram": histogram_text(hist),
            "lcgs_published": self.published,
            "lcg_rate_hz": self._lcg_rate.rate(self.published),
            "rollout_requests": self.requests["rollout"],
            "rollout_rate_hz": self._rollout_rate.rate(self.requests["rollout"]),
            "rollout_ms_mean": 1e3 * mean_s,
            "rollout_ms_max": 1e3 * max_s,
            "predict_requests": self.requests["predict"],
            "requests_rejected": rejected,
            "memo_hit_rate": memo.hits / seen if seen else None,
            "online_learning": bool(self.p["online_learning"]),
            "online_updates": self.updates,
            "skipped_noisy": self.skipped_noisy,
            "inputs_dropped": dropped,
        })  # fmt: skip

    def close(self) -> None:
        if self.optimizer is not None and self.p["checkpoint_out"] and self.updates:
            atomic_save(self.model, Path(self.p["checkpoint_out"]))
        memo = getattr(self.model, "rollout_memo", None)
        reused = f", {memo.hits}/{memo.hits + memo.misses} rows from the memo" if memo else ""
        print(
            f"[model_node] served {self.requests} "
            f"({1e3 * self.rollout_seconds / max(1, self.requests['rollout']):.1f} ms per "
            f"/rollout in the callback{reused}); published {self.published} LCGs; "
            f"{self.updates} updates, skipped_noisy {self.skipped_noisy}",
            flush=True,
        )


def main(args: list[str] | None = None) -> int:
    """Entry point (``model_node``)."""
    from .runtime import keep_freed_memory

    keep_freed_memory()
    return run_node(ModelNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
