"""The fcdl topic and service table and QoS profiles as plain data (no rclpy import).

QoS profiles are described by :class:`QosSpec`; :mod:`fcdl_sim.ros.qos` turns them into
``rclpy.qos.QoSProfile`` objects and :mod:`fcdl_sim.ros.mcap_io` into the rosbag2
``offered_qos_profiles`` YAML.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile: history depth, reliability and durability (keep-last history)."""

    depth: int
    reliable: bool = True
    transient_local: bool = False

    @property
    def durability(self) -> str:
        return "transient_local" if self.transient_local else "volatile"

    @property
    def reliability(self) -> str:
        return "reliable" if self.reliable else "best_effort"


#: /state and /action: reliable, keep-last. Lock-step traffic has one message in flight, so a
#: modest depth only matters for slow subscribers (recorder, model node).
STREAM_QOS = QosSpec(depth=50)
#: /lcg and /env_spec: latched (transient-local, depth 1).
LATCHED_QOS = QosSpec(depth=1, transient_local=True)
#: /diagnostics: reliable, volatile, a short queue (one array per node and second).
DIAGNOSTICS_QOS = QosSpec(depth=10)


@dataclass(frozen=True)
class TopicInfo:
    """A topic of the node graph: name, ROS type name and QoS."""

    name: str
    type_name: str
    qos: QosSpec


TOPICS: dict[str, TopicInfo] = {
    t.name: t
    for t in (
        TopicInfo("/env_spec", "fcdl_msgs/msg/EnvSpec", LATCHED_QOS),
        TopicInfo("/state", "fcdl_msgs/msg/FactoredState", STREAM_QOS),
        TopicInfo("/action", "fcdl_msgs/msg/Action", STREAM_QOS),
        TopicInfo("/lcg", "fcdl_msgs/msg/LocalCausalGraph", LATCHED_QOS),
        # standard messages beside the custom ones (the custom ones stay the source of truth)
        TopicInfo("/lcg/image", "sensor_msgs/msg/Image", LATCHED_QOS),
        TopicInfo("/lcg/codes/image", "sensor_msgs/msg/Image", LATCHED_QOS),
        TopicInfo("/scene/markers", "visualization_msgs/msg/MarkerArray", STREAM_QOS),
        TopicInfo("/scene/poses", "geometry_msgs/msg/PoseArray", STREAM_QOS),
        TopicInfo("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", DIAGNOSTICS_QOS),
    )
}
#: The fcdl_msgs topics of the node graph (what the recorder recorded before the standard
#: topics were added; ``bench_ros`` records only these when the standard topics are off).
CUSTOM_TOPICS = ("/env_spec", "/state", "/action", "/lcg")

#: Services of the node graph and their ROS type names.
SERVICES: dict[str, str] = {
    "/predict": "fcdl_msgs/srv/Predict",
    "/rollout": "fcdl_msgs/srv/Rollout",
    "/reset": "fcdl_msgs/srv/ResetEnv",
}


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``"pkg/msg/Type"`` (or ``"pkg/Type"``) -> ``(pkg, "msg", Type)``."""
    parts = type_name.split("/")
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    raise ValueError(f"bad ROS type name {type_name!r}")
