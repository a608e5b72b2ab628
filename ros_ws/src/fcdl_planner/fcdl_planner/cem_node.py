"""CEM planner node: plans on each ``/state`` over the ``/rollout`` service, publishes ``/action``.

One service call per CEM iteration carries all candidates (``dedup`` off by default), the
start state is sent once when it is shared by every candidate. While the model node is
absent the node waits (and says so every ``wait_log_period`` s) and resumes when the service
comes back; a call that times out (e.g. the model node died mid-call) is retried with a fresh
plan of the latest state. Plans are reproducible: the CEM generator is re-seeded from
``(seed, episode, step)`` before every plan, so a retried plan and the in-process
evaluation (:func:`run_in_process`) pick the same actions.

The ``min_subscribers`` gate only holds the start of a run (so a recorder misses nothing);
once the first action is out, a reader that goes away (a stopped or killed recorder) is
logged and control goes on. ``horizon`` and ``num_candidates`` are checked at start against
the model node's largest possible request, and a request refused for exceeding the running
model node's ``max_request_rows`` stops this node with exit code 2 naming the parameter.

``/diagnostics`` every ``diagnostics_period`` s (``DIAGNOSTIC_KEYS["cem_node"]``): plan rate
and time, ``/rollout`` round trips, timeouts, failed plans, dropped inputs; its errors are
logged and never stop planning.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from fcdl_model.ros.serve import MAX_HORIZON
from fcdl_msgs.msg import Action as ActionMsg
from fcdl_msgs.msg import EnvSpec, FactoredState
from fcdl_msgs.srv import Rollout
from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.convert import (
    MessageError,
    StateRecord,
    as_array,
    as_numpy,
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
)
from fcdl_sim.ros.node_utils import ParameterError, declare, run_node, wait_future
from fcdl_sim.ros.sim_core import SimConfig, SimCore
from fcdl_sim.spec import FactoredSpec
from rclpy.node import Node

from fcdl_planner.cem import CEMConfig, CEMPlanner
from fcdl_planner.rewards import make_reward

DEFAULTS = {
    "seed": 0,
    "deterministic": True,
    "horizon": 3,
    "num_candidates": 64,
    "num_elites": 32,
    "num_iters": 5,
    "epsilon": 0.05,
    "dedup": False,
    "service_timeout": 2.0,
    "wait_log_period": 2.0,
    "torch_threads": 1,
    "min_subscribers": 1,
    "diagnostics_period": DIAGNOSTICS_PERIOD,  # seconds between /diagnostics (0: off)
}
#: The model node's largest configurable request (``max_request_rows`` <= 65,536).
ROWS_CEILING = 1 << 16
CHECKS = {
    "seed": (lambda v: v >= 0, ">= 0"),
    "horizon": (lambda v: 1 <= v <= MAX_HORIZON, f"in [1, {MAX_HORIZON}] (the model's limit)"),
    "num_candidates": (lambda v: v >= 1, ">= 1"),
    "num_elites": (lambda v: v >= 1, ">= 1 and <= num_candidates"),
    "num_iters": (lambda v: v >= 1, ">= 1"),
    "epsilon": (lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "service_timeout": (lambda v: v > 0, "> 0 seconds"),
    "wait_log_period": (lambda v: v > 0, "> 0 seconds"),
    "torch_threads": (lambda v: v >= 0, ">= 0 (0: torch default)"),
    "min_subscribers": (lambda v: v >= 0, ">= 0"),
    "diagnostics_period": DIAGNOSTICS_CHECK,
}


class ModelUnavailableError(RuntimeError):
    """The rollout service is absent, timed out or rejected the request."""


class RequestLimitError(ModelUnavailableError):
    """The model node refused a request for exceeding its size limits (not retryable)."""


def _ms(seconds: float | None) -> float | None:
    return None if seconds is None else 1e3 * seconds


def plan_seed(seed: int, episode: int, step: int) -> int:
    """Seed of the CEM generator for one plan (independent of earlier plans)."""
    return (int(seed) * 1_000_003 + int(episode) * 10_007 + int(step)) % (2**63 - 1)


def encode_rollout(states: torch.Tensor, actions: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Flat request arrays; the start state is sent once when every row shares it."""
    s = states.detach().cpu().numpy().astype(np.float32)
    if s.shape[0] > 1 and np.all(s == s[:1]):
        s = s[:1]
    a = actions.detach().cpu().numpy().astype(np.float32)
    return s.ravel(), a.ravel()


class ServiceRollout:
    """The CEM rollout callable over the ``/rollout`` service."""

    def __init__(self, node: Node, client, spec: FactoredSpec, timeout: float) -> None:
        self.node, self.client, self.spec, self.timeout = node, client, spec, timeout
        self.calls = 0
        self.seconds = 0.0  # time spent waiting for /rollout answers
        self.timeouts = 0
        self.window = Window()  # round trips of the current diagnostics period

    def __call__(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        B, H, _ = actions.shape
        s, a = encode_rollout(states, actions)
        req = Rollout.Request()
        req.batch_size, req.horizon, req.return_graphs = int(B), int(H), False
        req.states = as_array(s, np.float32)
        req.actions = as_array(a, np.float32)
        if not self.client.service_is_ready():
            raise ModelUnavailableError("/rollout is not available")
        t0 = time.perf_counter()
        future = self.client.call_async(req)
        done = wait_future(self.node.executor, future, self.timeout)
        spent = time.perf_counter() - t0
        self.seconds += spent
        if not done:
            self.timeouts += 1
            self.client.remove_pending_request(future)
            raise ModelUnavailableError(f"/rollout timed out after {self.timeout} s")
        resp = future.result()
        self.calls += 1
        self.window.add(spent)
        if resp is not None and not resp.success and "exceeds the limit" in resp.message:
            raise RequestLimitError(resp.message)
        if resp is None or not resp.success:
            raise ModelUnavailableError(
                f"/rollout rejected the request: {getattr(resp, 'message', '')}"
            )
        out = as_numpy(resp.states, np.float32)
        if out.size != B * H * self.spec.state_width:
            raise ModelUnavailableError(f"/rollout returned {out.size} floats")
        return torch.from_numpy(out.reshape(B, H, self.spec.state_width))


class InProcessRollout:
    """The same rollout callable answered in-process with ``fcdl_model.ros.serve``."""

    def __init__(self, model, spec: FactoredSpec) -> None:
        from fcdl_model.ros import serve

        self.model, self.spec, self.serve = model, spec, serve
        self.calls = 0

    def __call__(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        B, H, _ = actions.shape
        s, a = encode_rollout(states, actions)
        st, ac = self.serve.parse_rollout(self.spec, B, H, s, a)
        ans = self.serve.rollout(self.model, st, ac, return_graphs=False)
        self.calls += 1
        return torch.from_numpy(ans.states.reshape(B, H, self.spec.state_width))


@dataclass
class Agent:
    """CEM planner + task reward for one spec; :meth:`act` is shared by node and in-process."""

    spec: FactoredSpec
    planner: CEMPlanner
    reward: object
    seed: int
    deterministic: bool

    @classmethod
    def build(cls, spec: FactoredSpec, rollout: Callable, cfg: CEMConfig, seed: int,
              deterministic: bool) -> Agent:  # fmt: skip
        reward = make_reward(spec)
        planner = CEMPlanner(spec, rollout, reward, cfg, seed=seed)
        return cls(spec, planner, reward, seed, deterministic)

    def act(self, rec: StateRecord) -> np.ndarray:
        """Class index per action variable (discrete) or the flat action (continuous)."""
        self.planner.gen.manual_seed(plan_seed(self.seed, rec.episode, rec.step))
        if hasattr(self.reward, "set_match") and rec.match.size:
            self.reward.set_match(rec.match)
        state = torch.from_numpy(rec.state[None])
        goal = torch.from_numpy(rec.goal[None]) if rec.goal.size else None
        res = self.planner.plan(state, goal, deterministic=self.deterministic)
        if res.indices is not None:
            return res.indices[0].cpu().numpy().astype(np.int64)
        return res.actions[0].cpu().numpy().astype(np.float32)


def cem_config(p: dict) -> CEMConfig:
    """CEMConfig from node parameters (errors name the parameter)."""
    if p["num_elites"] > p["num_candidates"]:
        raise ParameterError(
            f"parameter 'num_elites': {p['num_elites']} exceeds num_candidates "
            f"{p['num_candidates']}"
        )
    rows = int(p["num_candidates"]) * int(p["horizon"])
    if rows > ROWS_CEILING:
        raise ParameterError(
            f"parameter 'num_candidates': {p['num_candidates']} candidates x horizon "
            f"{p['horizon']} = {rows} sample-steps per /rollout exceeds the model node's "
            f"largest request ({ROWS_CEILING})"
        )
    return CEMConfig(
        horizon=int(p["horizon"]),
        num_candidates=int(p["num_candidates"]),
        num_elites=int(p["num_elites"]),
        num_iters=int(p["num_iters"]),
        epsilon=float(p["epsilon"]),
        dedup=bool(p["dedup"]),
    )


def flat_action(spec: FactoredSpec, act: np.ndarray) -> np.ndarray:
    """Planner output (class indices or flat continuous) -> flat action ``[Da]``."""
    if all(v.kind == "continuous" for v in spec.action):
        return act.astype(np.float32)
    out = np.zeros(spec.action_width, dtype=np.float32)
    for k, sl in enumerate(spec.action_slices()):
        out[sl.start + int(act[k])] = 1.0
    return out


def run_in_process(
    sim: SimConfig,
    model,
    cem: CEMConfig,
    seed: int,
    episodes: int,
    deterministic: bool = True,
    on_step: Callable[[StateRecord, np.ndarray], None] | None = None,
) -> list[float]:
    """The closed loop of sim_node + model_node + cem_node without ROS: episode returns.

    ``on_step(record, planner_output)`` sees every state that gets an action."""
    from fcdl_model.runtime import keep_freed_memory

    keep_freed_memory()
    core = SimCore(SimConfig(**{**sim.__dict__, "max_episodes": episodes}))
    spec = core.spec
    agent = Agent.build(spec, InProcessRollout(model, spec), cem, seed, deterministic)
    try:
        while not core.finished:
            rec = core.reset()
            while not rec.done:
                act = agent.act(rec)
                if on_step is not None:
                    on_step(rec, act)
                rec = core.step(core.env_action(flat_action(spec, act)))
    finally:
        core.close()
    return list(core.returns)


class CemNode(Node):
    """See the module docstring."""

    def __init__(self) -> None:
        super().__init__("cem_node")
        p = declare(self, DEFAULTS, CHECKS)
        self.cfg = cem_config(p)
        self.seed = int(p["seed"])
        self.deterministic = bool(p["deterministic"])
        self.timeout = float(p["service_timeout"])
        self.wait_log_period = float(p["wait_log_period"])
        self.min_subscribers = int(p["min_subscribers"])
        self._readers_lost_logged = False
        if p["torch_threads"] > 0:
            torch.set_num_threads(int(p["torch_threads"]))
        self.spec: FactoredSpec | None = None
        self.goal_width: int | None = None
        self.agent: Agent | None = None
        self.pending: StateRecord | None = None
        self.answered: tuple[int, int] | None = None
        self.waiting_since: float | None = None
        self._last_wait_log = 0.0
        self._retry_at = 0.0
        self._early: FactoredState | None = None
        self.plans = 0
        self.plan_seconds = 0.0
        self.plan_failures = 0  # plans retried (timeout, rejection, model gone mid-plan)
        self.inputs_dropped = 0  # malformed /state, /env_spec messages
        self._plan_window = Window()
        self._plan_rate = RateMeter()
        self._seen = (0, 0)  # (failures, dropped) at the last diagnostics
        self.client = self.create_client(Rollout, "/rollout")
        self.action_pub = self.create_publisher(ActionMsg, "/action", fq.STREAM)
        self.create_subscription(EnvSpec, "/env_spec", self._on_spec, fq.LATCHED)
        self.create_subscription(FactoredState, "/state", self._on_state, fq.STREAM)
        self.diagnostics = DiagnosticsTimer(
            self, "cem_node", self.health, float(p["diagnostics_period"])
        )
        self.get_logger().info(
            f"CEM H={self.cfg.horizon} C={self.cfg.num_candidates} K={self.cfg.num_elites} "
            f"iters={self.cfg.num_iters} seed={self.seed} deterministic={self.deterministic}"
        )

    def _on_spec(self, msg: EnvSpec) -> None:
        try:
            spec = spec_from_msg(msg)
        except MessageError as exc:
            self.inputs_dropped += 1
            self.get_logger().error(f"dropping malformed env spec: {exc}")
            return
        # a new spec (first one, or a task switch via /reset) rebuilds the planner; the match
        # set of the task comes with every state, so states need no matching spec
        self.spec, self.goal_width = spec, int(msg.goal_width)
        old = self.agent.planner.rollout if self.agent is not None else None
        rollout = ServiceRollout(self, self.client, spec, self.timeout)
        if isinstance(old, ServiceRollout):  # the counters run on across a task switch
            rollout.calls, rollout.seconds = old.calls, old.seconds
            rollout.timeouts, rollout.window = old.timeouts, old.window
        self.agent = Agent.build(spec, rollout, self.cfg, self.seed, self.deterministic)
        self.get_logger().info(f"env spec: {spec.env} task={spec.task}")
        if self._early is not None:
            early, self._early = self._early, None
            self._on_state(early)

    def _on_state(self, msg: FactoredState) -> None:
        if self.spec is None:  # /env_spec and the first /state can arrive in either order
            self._early = msg
            return
        try:
            rec = state_from_msg(msg, self.spec, self.goal_width)
        except MessageError as exc:
            self.inputs_dropped += 1
            self.get_logger().error(f"dropping malformed state: {exc}")
            return
        if rec.done or (rec.episode, rec.step) == self.answered:
            return
        self.pending = rec

    def _log_wait(self, what: str, rec: StateRecord) -> None:
        now = time.monotonic()
        if now - self._last_wait_log >= self.wait_log_period:
            self._last_wait_log = now
            self.get_logger().info(
                f"waiting for {what} before answering ({rec.episode}, {rec.step})"
            )

    def tick(self) -> None:
        """Plan for the pending state (called by the main loop, outside callbacks)."""
        rec, agent = self.pending, self.agent
        if rec is None or agent is None or time.monotonic() < self._retry_at:
            return
        readers = self.action_pub.get_subscription_count()
        if readers < self.min_subscribers:
            if self.plans == 0:  # the gate holds only the start of the run
                self._log_wait(f"{self.min_subscribers} /action subscriber(s)", rec)
                return
            if not self._readers_lost_logged:
                self._readers_lost_logged = True
                self.get_logger().warning(
                    f"/action has {readers} reader(s) < min_subscribers "
                    f"{self.min_subscribers} (a recorder left?); control goes on"
                )
        elif self._readers_lost_logged:
            self._readers_lost_logged = False
        if not self.client.service_is_ready():
            now = time.monotonic()
            if self.waiting_since is None:
                self.waiting_since = now
            if now - self._last_wait_log >= self.wait_log_period:
                self._last_wait_log = now
                self.get_logger().warning(
                    f"waiting for the /rollout service (model_node) to plan episode "
                    f"{rec.episode} step {rec.step} ({now - self.waiting_since:.1f} s)"
                )
            return
        try:
            t0 = time.perf_counter()
            act = agent.act(rec)
            spent = time.perf_counter() - t0
            self.plan_seconds += spent
            self._plan_window.add(spent)
        except RequestLimitError as exc:
            name = "horizon" if str(exc).startswith("horizon") else "num_candidates"
            raise ParameterError(
                f"parameter '{name}': the model node refuses these plans: {exc}"
            ) from None
        except ModelUnavailableError as exc:
            self.plan_failures += 1
            self.get_logger().warning(
                f"plan for ({rec.episode}, {rec.step}) failed: {exc}; retrying",
                throttle_duration_sec=self.wait_log_period,
            )
            if self.waiting_since is None:
                self.waiting_since = time.monotonic()
            self._retry_at = time.monotonic() + 0.1
            return
        if self.waiting_since is not None:
            self.get_logger().info(
                f"model back after {time.monotonic() - self.waiting_since:.1f} s; resuming"
            )
            self.waiting_since = None
        msg = ActionMsg()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = "cem"
        msg.episode, msg.step = rec.episode, rec.step
        if all(v.kind == "continuous" for v in agent.spec.action):
            msg.continuous = as_array(act, np.float32)
        else:
            msg.discrete = as_array(act, np.int64)
        self.action_pub.publish(msg)
        self.plans += 1
        self.answered = (rec.episode, rec.step)
        if self.pending is rec:
            self.pending = None

    def health(self) -> Health:
        """The values of ``/diagnostics`` (``DIAGNOSTIC_KEYS["cem_node"]``)."""
        rollout = self.agent.planner.rollout if self.agent is not None else None
        window = getattr(rollout, "window", None)
        _n, lat_mean, lat_max = window.take() if window is not None else (0, None, None)
        _n, plan_mean, plan_max = self._plan_window.take()
        fresh = (self.plan_failures - self._seen[0], self.inputs_dropped - self._seen[1])
        self._seen = (self.plan_failures, self.inputs_dropped)
        waiting = self.waiting_since is not None
        if waiting:
            level, text = WARN, "waiting for the /rollout service (model_node)"
        elif any(fresh):
            level, text = WARN, f"{fresh[0]} plan(s) retried, {fresh[1]} input(s) dropped"
        elif self.agent is None:
            level, text = OK, "waiting for /env_spec"
        else:
            level, text = OK, "planning"
        return Health(level, text, {
            "plans": self.plans,
            "plan_rate_hz": self._plan_rate.rate(self.plans),
            "plan_ms_mean": _ms(plan_mean),
            "plan_ms_max": _ms(plan_max),
            "rollout_calls": getattr(rollout, "calls", 0),
            "rollout_latency_ms_mean": _ms(lat_mean),
            "rollout_latency_ms_max": _ms(lat_max),
            "rollout_timeouts": getattr(rollout, "timeouts", 0),
            "plan_failures": self.plan_failures,
            "waiting_for_model": waiting,
            "inputs_dropped": self.inputs_dropped,
            "horizon": self.cfg.horizon,
            "num_candidates": self.cfg.num_candidates,
            "num_iters": self.cfg.num_iters,
        })  # fmt: skip

    def close(self) -> None:
        rollout = self.agent.planner.rollout if self.agent is not None else None
        calls = getattr(rollout, "calls", 0)
        waited = getattr(rollout, "seconds", 0.0)
        per_plan = 1e3 * self.plan_seconds / max(1, self.plans)
        per_call = 1e3 * waited / max(1, calls)
        print(
            f"[cem_node] published {self.plans} actions; {per_plan:.1f} ms per plan, "
            f"{calls} /rollout calls, {per_call:.1f} ms per call (round trip)",
            flush=True,
        )


def main(args: list[str] | None = None) -> int:
    """Entry point (``cem_node``)."""
    from fcdl_model.runtime import keep_freed_memory

    keep_freed_memory()  # the in-process backend runs the model here
    return run_node(CemNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
