"""Simulator node: owns one environment and advances it in lock-step with ``/action``.

Publishes the env spec on ``/env_spec`` (latched) and the observed factored state on
``/state`` after every reset and step; steps on each ``/action`` that answers the current
state (older or duplicate answers are ignored); resets when an episode ends and on the
``/reset`` service; stops (exit 0) after ``max_episodes`` episodes. The first state is
published once ``/state`` has ``min_subscribers`` subscribers, so no consumer misses it.
"""

from __future__ import annotations

from fcdl_msgs.msg import Action, EnvSpec, FactoredState
from fcdl_msgs.srv import ResetEnv
from rclpy.duration import Duration
from rclpy.node import Node

from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.convert import MessageError, action_from_msg, spec_to_msg, state_to_msg
from fcdl_sim.ros.node_utils import ParameterError, declare, run_node
from fcdl_sim.ros.sim_core import ENVS, ConfigError, SimConfig, SimCore, validate_config
from fcdl_sim.ros.topics import QosSpec

DEFAULTS = {
    "env": "chemical",
    "rule": "full_fork",
    "task": "train",
    "noise": 100.0,
    "noisy_nodes": [-1],  # [-1]: the task's default noisy nodes
    "mechanism_seed": 0,
    "mechanisms": "",
    "seed": 0,
    "max_episodes": 0,
    "max_steps": 0,
    "backend": "robosuite",  # Magnetic only: robosuite | mujoco
    "min_subscribers": 1,
    "frame_id": "sim",
    "service_queue_depth": 1000,  # /reset requests that may wait (rclpy's default: 10)
}

CHECKS = {
    "env": (lambda v: v in ENVS, f"one of {sorted(ENVS)}"),
    "rule": (lambda v: v in ("full_fork", "full_chain", ""), "full_fork or full_chain"),
    "task": (
        lambda v: v in ("train", "test", "test1", "test2", "test3"),
        "train, test1, test2, test3 (Chemical) or train, test (Magnetic)",
    ),  # fmt: skip
    "noise": (lambda v: 0.0 <= v < float("inf"), "a finite value >= 0"),
    "noisy_nodes": (lambda v: list(v) == [-1] or all(i >= 0 for i in v), "[-1] or node indices"),
    "max_episodes": (lambda v: v >= 0, ">= 0 (0: unlimited)"),
    "max_steps": (lambda v: v >= 0, ">= 0 (0: the env's own episode length)"),
    "backend": (lambda v: v in ("robosuite", "mujoco"), "robosuite or mujoco (Magnetic)"),
    "min_subscribers": (lambda v: v >= 0, ">= 0"),
    "mechanism_seed": (lambda v: v >= 0, ">= 0"),
    "frame_id": (lambda v: len(v.strip()) > 0, "a non-empty frame name"),
    "service_queue_depth": (lambda v: v >= 1, ">= 1"),
}


class SimNode(Node):
    """Lock-step simulator (see module docstring)."""

    def __init__(self) -> None:
        super().__init__("sim_node")
        p = declare(self, DEFAULTS, CHECKS)
        self.cfg = SimConfig(
            env=p["env"],
            rule=p["rule"],
            task=p["task"],
            noise=float(p["noise"]),
            noisy_nodes=[]
            if list(p["noisy_nodes"]) == [-1]
            else [int(i) for i in p["noisy_nodes"]],
            mechanism_seed=int(p["mechanism_seed"]),
            mechanisms=p["mechanisms"],
            seed=int(p["seed"]),
            max_episodes=int(p["max_episodes"]),
            max_steps=int(p["max_steps"]),
            backend=p["backend"],
        )
        try:
            validate_config(self.cfg)
            self.core = SimCore(self.cfg)
        except ConfigError as exc:
            raise ParameterError(f"parameter '{exc.field}': {exc}") from None
        except (ValueError, OSError, KeyError) as exc:  # anything the checks did not foresee
            raise ParameterError(f"parameter 'env': cannot build the env: {exc}") from None
        self.frame_id = p["frame_id"]
        self.min_subscribers = int(p["min_subscribers"])
        self.finished = False
        self.started = False
        self.published = 0
        self.spec_pub = self.create_publisher(EnvSpec, "/env_spec", fq.LATCHED)
        self.state_pub = self.create_publisher(FactoredState, "/state", fq.STREAM)
        self.create_subscription(Action, "/action", self._on_action, fq.STREAM)
        srv_qos = fq.profile(QosSpec(depth=int(p["service_queue_depth"])))
        self.create_service(ResetEnv, "/reset", self._on_reset, qos_profile=srv_qos)
        self._publish_spec()
        self._start_timer = self.create_timer(0.02, self._maybe_start)
        self.get_logger().info(
            f"{self.cfg.env} rule={self.core.rule or '-'} task={self.cfg.task} "
            f"seed={self.cfg.seed} max_episodes={self.cfg.max_episodes or 'inf'}; waiting for "
            f"{self.min_subscribers} /state subscriber(s)"
        )

    # ----------------------------------------------------------------- publishing
    def _stamp(self, msg) -> None:
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame_id

    def _publish_spec(self) -> None:
        msg = spec_to_msg(self.core.spec, self.core.goal_width, self.core.rule)
        self._stamp(msg)
        self.spec_pub.publish(msg)

    def _publish_state(self) -> FactoredState:
        assert self.core.current is not None
        msg = state_to_msg(self.core.current)
        self._stamp(msg)
        self.state_pub.publish(msg)
        self.published += 1
        return msg

    def _maybe_start(self) -> None:
        if self.started or self.state_pub.get_subscription_count() < self.min_subscribers:
            return
        self.started = True
        self._start_timer.cancel()
        self.core.reset()
        self._publish_state()

    # ----------------------------------------------------------------- callbacks
    def _on_action(self, msg: Action) -> None:
        cur = self.core.current
        if cur is None or self.finished:
            return
        if (msg.episode, msg.step) != (cur.episode, cur.step) or cur.done:
            self.get_logger().debug(
                f"ignoring action for ({msg.episode}, {msg.step}); current ({cur.episode}, "
                f"{cur.step})"
            )
            return
        try:
            flat = action_from_msg(msg, self.core.spec)
        except MessageError as exc:
            self.get_logger().warning(f"dropping malformed action: {exc}")
            return
        rec = self.core.step(self.core.env_action(flat))
        self._publish_state()
        if rec.done:
            self.get_logger().info(
                f"episode {rec.episode} return {self.core.returns[-1]:.4f} success {rec.success}"
            )
            if self.core.finished:
                self._finish()
            else:
                self.core.reset()
                self._publish_state()

    def _on_reset(self, request: ResetEnv.Request, response: ResetEnv.Response):
        if self.finished or self.core.started_all:
            response.success = False
            response.message = "max_episodes reached"
            return response
        task = request.task.strip()
        try:
            old_task = self.core.task
            self.core.reset(
                seed=int(request.seed) if request.seed >= 0 else None, task=task or None
            )
        except ValueError as exc:
            response.success = False
            response.message = f"reset failed: {exc}"
            return response
        self.started = True
        self._start_timer.cancel()
        if self.core.task != old_task:
            self._publish_spec()
        response.state = self._publish_state()
        response.success = True
        response.message = f"episode {self.core.episode}"
        return response

    def _finish(self) -> None:
        # the last (terminal) state must reach every reader before this node exits: a writer
        # destroyed right after publishing drops samples that are not acknowledged yet
        if not self.state_pub.wait_for_all_acked(Duration(seconds=5.0)):
            self.get_logger().warning("not every reader acknowledged the last state")
        self.finished = True
        rets = ", ".join(f"{r:.4f}" for r in self.core.returns)
        self.get_logger().info(
            f"done after {len(self.core.returns)} episodes; published {self.published} states; "
            f"returns [{rets}]"
        )

    def close(self) -> None:
        self.core.close()


def main(args: list[str] | None = None) -> int:
    """Entry point (``sim_node``)."""
    return run_node(SimNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
