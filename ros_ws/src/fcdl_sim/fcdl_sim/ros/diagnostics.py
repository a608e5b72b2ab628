"""``/diagnostics`` of a node: the shared ``DiagnosticStatus`` builder and a timer that
publishes one ``DiagnosticArray`` per period.

The timer is the only caller of the node's collect function; whatever goes wrong there
(collecting, building, publishing) is caught and logged (throttled), so a diagnostics
problem never stops or delays the node's real work beyond one small callback per period.
"""

from __future__ import annotations

from collections.abc import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from . import qos as fq
from .health import HARDWARE_ID, STATUS_NAMES, Health, key_values

_LEVELS = {0: DiagnosticStatus.OK, 1: DiagnosticStatus.WARN, 2: DiagnosticStatus.ERROR}


def status_msg(node: str, health: Health) -> DiagnosticStatus:
    """The ``DiagnosticStatus`` of one node (keys checked against ``DIAGNOSTIC_KEYS``)."""
    msg = DiagnosticStatus()
    msg.level = _LEVELS.get(int(health.level), DiagnosticStatus.ERROR)
    msg.name = STATUS_NAMES[node]
    msg.message = str(health.message)
    msg.hardware_id = HARDWARE_ID
    msg.values = [KeyValue(key=k, value=v) for k, v in key_values(node, health.values)]
    return msg


class DiagnosticsTimer:
    """Publishes ``collect()`` on ``/diagnostics`` every ``period`` s (0: never)."""

    def __init__(self, node: Node, name: str, collect: Callable[[], Health],
                 period: float) -> None:  # fmt: skip
        self.node, self.name, self.collect = node, name, collect
        self.published = 0
        self.errors = 0
        self.pub = None
        if period > 0:
            self.pub = node.create_publisher(
                DiagnosticArray, "/diagnostics", fq.topic_qos("/diagnostics")
            )
            node.create_timer(float(period), self.publish)

    def publish(self) -> bool:
        """Publish one array now; False (and a throttled error log) when anything failed."""
        if self.pub is None:
            return False
        try:
            msg = DiagnosticArray()
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.status = [status_msg(self.name, self.collect())]
            self.pub.publish(msg)
        except Exception as exc:  # noqa: BLE001 - a viewer-side feature must never stop control
            self.errors += 1
            self.node.get_logger().error(
                f"diagnostics not published ({self.errors} time(s)): {type(exc).__name__}: {exc}",
                throttle_duration_sec=10.0,
            )
            return False
        self.published += 1
        return True
