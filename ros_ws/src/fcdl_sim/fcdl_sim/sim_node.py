"""Simulator node: owns one environment and advances it in lock-step with ``/action``.

Publishes the env spec on ``/env_spec`` (latched) and the observed factored state on
``/state`` after every reset and step; steps on each ``/action`` that answers the current
state (older or duplicate answers are ignored); resets when an episode ends and on the
``/reset`` service; stops (exit 0) after ``max_episodes`` episodes. The first state is
published once ``/state`` has ``min_subscribers`` subscribers, so no consumer misses it.

Beside the custom topics: on Magnetic, ``/scene/markers`` and ``/scene/poses`` with every
state (``publish_scene``; same header as the state); ``/diagnostics`` every
``diagnostics_period`` s (keys: ``fcdl_sim.ros.health.DIAGNOSTIC_KEYS["sim_node"]``) and
once more when the last episode ends. Neither can stop or delay the lock-step: their
errors are logged and counted.
"""

from __future__ import annotations

from fcdl_msgs.msg import Action, EnvSpec, FactoredState
from fcdl_msgs.srv import ResetEnv
from rclpy.duration import Duration
from rclpy.node import Node

from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.convert import MessageError, action_from_msg, spec_to_msg, state_to_msg
from fcdl_sim.ros.diagnostics import DiagnosticsTimer
from fcdl_sim.ros.health import DIAGNOSTICS_CHECK, DIAGNOSTICS_PERIOD, OK, WARN, Health, RateMeter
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
    "publish_scene": True,  # Magnetic: /scene/markers and /scene/poses with every state
    "diagnostics_period": DIAGNOSTICS_PERIOD,  # seconds between /diagnostics (0: off)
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
    "diagnostics_period": DIAGNOSTICS_CHECK,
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
        self.actions_ignored = 0  # answers to another state (older, duplicate, terminal)
        self.actions_dropped = 0  # malformed /action messages
        self.resets_served = 0
        self.scene_errors = 0
        self._dropped_seen = 0
        self._rate = RateMeter()
        self.spec_pub = self.create_publisher(EnvSpec, "/env_spec", fq.LATCHED)
        self.state_pub = self.create_publisher(FactoredState, "/state", fq.STREAM)
        self.create_subscription(Action, "/action", self._on_action, fq.STREAM)
        srv_qos = fq.profile(QosSpec(depth=int(p["service_queue_depth"])))
        self.create_service(ResetEnv, "/reset", self._on_reset, qos_profile=srv_qos)
        self.scene_pubs = None
        if self.cfg.env == "magnetic" and p["publish_scene"]:
            from geometry_msgs.msg import PoseArray
            from visualization_msgs.msg import MarkerArray

            self.scene_pubs = (
                self.create_publisher(MarkerArray, "/scene/markers", fq.STREAM),
                self.create_publisher(PoseArray, "/scene/poses", fq.STREAM),
            )
        self.diagnostics = DiagnosticsTimer(
            self, "sim_node", self.health, float(p["diagnostics_period"])
        )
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
        if self.scene_pubs is not None:
            self._publish_scene(msg)
        return msg

    def _publish_scene(self, state: FactoredState) -> None:
        """Markers and poses of the Magnetic scene in ``state`` (errors logged, not raised)."""
        try:
            from fcdl_sim.magnetic.scene_view import scene_view
            from fcdl_sim.ros.scene_msgs import markers_msg, poses_msg

            view = scene_view(self.core.current.state)
            self.scene_pubs[0].publish(markers_msg(view, state.header))
            self.scene_pubs[1].publish(poses_msg(view, state.header))
        except Exception as exc:  # noqa: BLE001 - a viewer topic must never stop the sim
            self.scene_errors += 1
            self.get_logger().error(
                f"/scene not published ({self.scene_errors} time(s)): {exc}",
                throttle_duration_sec=10.0,
            )

    def health(self) -> Health:
        """The values of ``/diagnostics`` (``DIAGNOSTIC_KEYS["sim_node"]``)."""
        cur = self.core.current
        new_drops = self.actions_dropped - self._dropped_seen
        self._dropped_seen = self.actions_dropped
        if self.finished:
            level, text = OK, f"finished {len(self.core.returns)} episodes"
        elif not self.started:
            level, text = OK, f"waiting for {self.min_subscribers} /state subscriber(s)"
        elif new_drops:
            level, text = WARN, f"dropped {new_drops} malformed action(s)"
        else:
            level, text = OK, "running"
        return Health(level, text, {
            "env": self.cfg.env,
            "task": self.core.task,
            "episode": self.core.episode,
            "step": cur.step if cur is not None else 0,
            "episodes_finished": len(self.core.returns),
            "states_published": self.published,
            "state_rate_hz": self._rate.rate(self.published),
            "last_return": self.core.returns[-1] if self.core.returns else None,
            "actions_ignored": self.actions_ignored,
            "actions_dropped": self.actions_dropped,
            "resets_served": self.resets_served,
        })  # fmt: skip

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
            self.actions_ignored += 1
            self.get_logger().debug(
                f"ignoring action for ({msg.episode}, {msg.step}); current ({cur.episode}, "
                f"{cur.step})"
            )
            return
        try:
            flat = action_from_msg(msg, self.core.spec)
        except MessageError as exc:
            self.actions_dropped += 1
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
        self.resets_served += 1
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
        self.diagnostics.publish()  # the final counts (the node exits after this)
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
