"""Republish an MCAP log with its recorded QoS: ``play run.mcap [--rate R] [--topics ...]``.

Each channel gets a publisher of the recorded type (schema name ``pkg/msg/Type``) with the
QoS from its ``offered_qos_profiles`` metadata, so latched topics (``/env_spec``, ``/lcg``)
are latched again. Messages are sent as recorded CDR bytes, spaced by their log times
divided by ``--rate`` (``--rate 0``: as fast as possible). After the last message the player
stays up ``--hold`` seconds so late subscribers of latched topics still get them.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor

from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.mcap_io import iter_raw
from fcdl_sim.ros.node_utils import tool_session
from fcdl_sim.ros.topics import TOPICS


def _import(type_name: str) -> type:
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def main(argv: list[str] | None = None) -> int:
    """Entry point (``play``)."""
    ap = argparse.ArgumentParser(prog="play", description=__doc__.splitlines()[0])
    ap.add_argument("path", help="MCAP file (rosbag2 layout)")
    ap.add_argument("--rate", type=float, default=1.0, help="speed factor (0: no waiting)")
    ap.add_argument("--topics", nargs="*", help="only these topics")
    ap.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="wait until every topic has N subscribers before playing",
    )
    ap.add_argument("--wait-timeout", type=float, default=10.0)
    ap.add_argument("--hold", type=float, default=1.0, help="seconds to stay up at the end")
    args, ros_args = ap.parse_known_args(argv)
    if args.rate < 0:
        ap.error("--rate must be >= 0")

    messages = list(iter_raw(args.path, topics=args.topics))
    rclpy.init(args=["play", *ros_args])
    node = rclpy.create_node("fcdl_play")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    pubs = {}
    with tool_session(node):
        for m in messages:
            if m.topic in pubs:
                continue
            qos = (fq.from_offered(m.qos[0]) if m.qos
                   else fq.topic_qos(m.topic) if m.topic in TOPICS else fq.STREAM)  # fmt: skip
            pubs[m.topic] = node.create_publisher(_import(m.type_name), m.topic, qos)
        if args.wait_subscribers:
            deadline = time.monotonic() + args.wait_timeout
            while any(p.get_subscription_count() < args.wait_subscribers for p in pubs.values()):
                if time.monotonic() > deadline:
                    print("play: subscribers did not appear in time; playing anyway",
                          file=sys.stderr)  # fmt: skip
                    break
                executor.spin_once(timeout_sec=0.02)
        t_wall0 = time.monotonic()
        t_log0 = messages[0].log_time if messages else 0
        for m in messages:
            if args.rate > 0:
                due = t_wall0 + (m.log_time - t_log0) / 1e9 / args.rate
                while (delay := due - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=min(delay, 0.05))
            pubs[m.topic].publish(m.data)
        counts: dict[str, int] = {}
        for m in messages:
            counts[m.topic] = counts.get(m.topic, 0) + 1
        print(f"play: published {counts}", flush=True)
        end = time.monotonic() + args.hold
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
