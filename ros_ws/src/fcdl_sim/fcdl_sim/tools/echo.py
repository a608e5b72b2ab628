"""Print the messages of an fcdl topic like ``ros2 topic echo`` (``echo /lcg [--once]``).

The QoS follows the topic's publishers: when any publisher offers transient-local durability
(``/lcg``, ``/env_spec``), the subscription asks for it too, so the last latched message is
printed even if it was published before this program started.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from fcdl_sim.ros.node_utils import tool_session
from fcdl_sim.ros.topics import TOPICS
from fcdl_sim.ros.yamlish import to_yaml


def _import(type_name: str) -> type:
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _discover(node, topic: str, wait: float) -> tuple[str | None, QoSProfile | None]:
    """Type and a matching QoS of ``topic`` from its publishers (waits up to ``wait`` s)."""
    deadline = time.monotonic() + wait
    while True:
        infos = node.get_publishers_info_by_topic(topic)
        if infos:
            latched = any(
                i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
            )
            reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=1 if latched else 50,
                durability=DurabilityPolicy.TRANSIENT_LOCAL
                if latched
                else DurabilityPolicy.VOLATILE,
                reliability=ReliabilityPolicy.RELIABLE
                if reliable
                else ReliabilityPolicy.BEST_EFFORT,
            )
            return infos[0].topic_type, qos
        if time.monotonic() >= deadline:
            return None, None
        time.sleep(0.05)


def main(argv: list[str] | None = None) -> int:
    """Entry point (``echo``)."""
    parser = argparse.ArgumentParser(prog="echo", description=__doc__.splitlines()[0])
    parser.add_argument("topic", help="topic name, e.g. /lcg")
    parser.add_argument("--once", action="store_true", help="print one message and exit")
    parser.add_argument("-n", "--count", type=int, default=0, help="exit after N messages")
    parser.add_argument("--type", help="message type (pkg/msg/Type); default: from the graph")
    parser.add_argument("--no-arr", action="store_true", help="print sequence lengths only")
    parser.add_argument("--flow", action="store_true", help="print sequences on one line")
    parser.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        help="exit (code 1) after this many seconds without output; 0: never",
    )
    parser.add_argument(
        "--discovery",
        type=float,
        default=2.0,
        help="seconds to wait for a publisher to learn the type/QoS",
    )
    args, ros_args = parser.parse_known_args(argv)
    topic = args.topic if args.topic.startswith("/") else "/" + args.topic
    limit = 1 if args.once else max(0, args.count)

    rclpy.init(args=["echo", *ros_args])
    node = rclpy.create_node(f"echo_{abs(hash((topic, time.time_ns()))) % 10**8}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    received = 0
    code = 0
    with tool_session(node):
        type_name, qos = _discover(node, topic, args.discovery)
        known = TOPICS.get(topic)
        if args.type:
            type_name = args.type
        if type_name is None and known is not None:
            type_name = known.type_name
        if type_name is None:
            print(
                f"echo: topic {topic} has no publisher and no known type (use --type)",
                file=sys.stderr,
            )
            return 1
        if qos is None:  # no publisher yet: use the topic table's QoS
            from fcdl_sim.ros import qos as fq

            qos = fq.topic_qos(topic) if known is not None else fq.STREAM

        def on_msg(msg) -> None:
            nonlocal received
            if limit and received >= limit:
                return
            received += 1
            sys.stdout.write(to_yaml(msg, no_arr=args.no_arr, flow=args.flow) + "\n---\n")
            sys.stdout.flush()

        node.create_subscription(_import(type_name), topic, on_msg, qos)
        start = time.monotonic()
        while rclpy.ok() and not (limit and received >= limit):
            executor.spin_once(timeout_sec=0.05)
            if args.timeout and received == 0 and time.monotonic() - start > args.timeout:
                print(f"echo: no message on {topic} within {args.timeout} s", file=sys.stderr)
                code = 1
                break
    return code


if __name__ == "__main__":
    raise SystemExit(main())
