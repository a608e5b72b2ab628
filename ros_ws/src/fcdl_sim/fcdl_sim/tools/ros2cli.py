"""The ``ros2`` verbs this project's users type, for installs without a ROS distribution.

The PyPI ROS wheels (this project's default install) bring rclpy but no ``ros2`` command.
``scripts/setup.sh`` then puts this one in the venv (``.venv/bin/ros2``); with
``/opt/ros/jazzy`` present nothing is installed and the real CLI is used. Argument forms and
output shapes follow the real CLI where it has them:

* ``ros2 run PKG EXECUTABLE [args ...]`` — looked up in the ament index
  (``<prefix>/lib/PKG/EXECUTABLE``), like the real one; ``--ros-args ...`` pass through;
* ``ros2 topic list [-t]``, ``ros2 topic info TOPIC``, ``ros2 topic echo TOPIC [--once]``,
  ``ros2 topic hz TOPIC [--window N]``;
* ``ros2 node list``;
* ``ros2 bag info BAG``, ``ros2 bag play BAG`` (a bag directory or an ``.mcap`` file).

Any other verb prints that it is not available on this install and what to use instead.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from pathlib import Path

DISCOVERY_S = 1.5  # how long list/info wait for the graph to be discovered
DISCOVERY_MAX_S = 6.0  # ... and at most, when waiting for a named entity
NOT_AVAILABLE = (
    "ros2 {verb}: not available on this install (PyPI ROS wheels, no ROS distribution); "
    "available: ros2 run, ros2 topic list|echo|hz|info, ros2 node list, ros2 bag info|play. "
    "For the rest install ROS 2 Jazzy (docs/ros.md)."
)


# ---------------------------------------------------------------------------------- run
def executable_path(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` of an installed package (ament index)."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError:
        raise LookupError(f"Package '{package}' not found") from None
    path = prefix / "lib" / package / executable
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise LookupError("No executable found")
    return path


def cmd_run(args: argparse.Namespace) -> int:
    try:
        path = executable_path(args.package, args.executable)
    except LookupError as exc:
        print(exc, file=sys.stderr)
        return 1
    os.execv(str(path), [str(path), *args.argv])
    return 0  # not reached


# ---------------------------------------------------------------------------------- graph
@contextlib.contextmanager
def _graph_node(name: str, until=None) -> Iterator:  # noqa: ANN001
    """A node of this CLI process, shut down on exit; with ``until``, the graph discovered
    first (:func:`_settle`)."""
    import rclpy

    rclpy.init(args=[name])
    node = rclpy.create_node(f"{name}_{os.getpid()}", start_parameter_services=False)
    try:
        if until is not None:
            _settle(node, until)
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _settle(node, until, seconds: float = DISCOVERY_S) -> None:  # noqa: ANN001
    """Spin while discovery runs: ``seconds`` at least, and then until ``until(node)`` holds
    (at most ``DISCOVERY_MAX_S`` in all); the graph is seen through DDS discovery, so a
    one-shot query right after start-up can miss entities."""
    from rclpy.executors import SingleThreadedExecutor

    ex = SingleThreadedExecutor()
    ex.add_node(node)
    start = time.monotonic()
    while True:
        ex.spin_once(timeout_sec=0.05)
        waited = time.monotonic() - start
        if waited >= DISCOVERY_MAX_S or (waited >= seconds and until(node)):
            return


def _graph_settled():  # noqa: ANN202
    """A condition for :func:`_settle`: another node is seen and the topic set has not
    changed for a second."""
    seen: dict[str, object] = {"topics": None, "since": time.monotonic()}

    def settled(node) -> bool:  # noqa: ANN001
        topics = tuple(sorted(n for n, _ in node.get_topic_names_and_types()))
        if topics != seen["topics"]:
            seen["topics"], seen["since"] = topics, time.monotonic()
        others = [n for n, _ in node.get_node_names_and_namespaces() if not _own(n)]
        return bool(others) and time.monotonic() - float(seen["since"]) >= 1.0

    return settled


def _own(name: str) -> bool:
    """Whether a graph entry belongs to this CLI process itself."""
    return name.endswith(f"_{os.getpid()}")


def cmd_topic_list(args: argparse.Namespace) -> int:
    with _graph_node("ros2_topic_list", _graph_settled()) as node:
        for name, types in sorted(node.get_topic_names_and_types()):
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def cmd_topic_info(args: argparse.Namespace) -> int:
    topic = args.topic if args.topic.startswith("/") else "/" + args.topic

    def seen(n) -> bool:  # noqa: ANN001
        return n.count_publishers(topic) + n.count_subscribers(topic) > 0

    with _graph_node("ros2_topic_info", seen) as node:
        types = dict(node.get_topic_names_and_types()).get(topic)
        if types is None:
            print(f"Unknown topic '{topic}'", file=sys.stderr)
            return 1
        print(f"Type: {'; '.join(types)}")
        print(f"Publisher count: {node.count_publishers(topic)}")
        subs = [i for i in node.get_subscriptions_info_by_topic(topic) if not _own(i.node_name)]
        print(f"Subscription count: {len(subs)}")
    return 0


def cmd_node_list(args: argparse.Namespace) -> int:
    with _graph_node("ros2_node_list", _graph_settled()) as node:
        names = {
            (ns.rstrip("/") + "/" + n)
            for n, ns in node.get_node_names_and_namespaces()
            if not _own(n)
        }
    for name in sorted(names):
        print(name)
    return 0


def cmd_topic_echo(args: argparse.Namespace) -> int:
    from fcdl_sim.tools import echo

    return echo.main([args.topic, *(["--once"] if args.once else []), *args.rest])


def rate_line(stamps: Sequence[float]) -> str | None:
    """The real ``ros2 topic hz`` report of arrival times ``stamps`` (seconds), or None with
    fewer than two."""
    if len(stamps) < 2:
        return None
    gaps = [b - a for a, b in zip(stamps[:-1], stamps[1:])]
    mean = sum(gaps) / len(gaps)
    std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
    rate = 1.0 / mean if mean > 0 else 0.0
    return (
        f"average rate: {rate:.3f}\n\tmin: {min(gaps):.3f}s max: {max(gaps):.3f}s "
        f"std dev: {std:.5f}s window: {len(stamps)}"
    )


def cmd_topic_hz(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from fcdl_sim.tools.echo import _discover, _import

    topic = args.topic if args.topic.startswith("/") else "/" + args.topic
    stamps: list[float] = []
    interrupted = (KeyboardInterrupt, ExternalShutdownException)
    with _graph_node("ros2_topic_hz") as node, contextlib.suppress(*interrupted):
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        type_name, qos = _discover(node, topic, 5.0)
        if type_name is None:
            print(f"WARNING: topic [{topic}] does not appear to be published yet", file=sys.stderr)
            return 1

        def on_msg(_msg) -> None:  # noqa: ANN001
            stamps.append(time.monotonic())
            del stamps[: max(0, len(stamps) - args.window)]

        node.create_subscription(_import(type_name), topic, on_msg, qos)
        next_print = time.monotonic() + 1.0
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() >= next_print:
                next_print += 1.0
                line = rate_line(stamps)
                if line is not None:
                    print(line, flush=True)
    return 0


# ---------------------------------------------------------------------------------- bag
def bag_files(path: str | os.PathLike[str]) -> list[Path]:
    """The MCAP files of a bag: a directory's ``*.mcap`` (sorted) or the file itself."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise FileNotFoundError(f"{p}: no .mcap file in the bag directory")
        return files
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such bag")
    return [p]


def bag_summary(path: str | os.PathLike[str]) -> dict:
    """Counts, types and time range of a bag, read message by message (a killed recording's
    file without a summary section is read up to its last complete record)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    topics: dict[str, dict] = {}
    start = end = None
    truncated = False
    files = bag_files(path)
    for f in files:
        with open(f, "rb") as fh:
            try:
                for schema, channel, msg in NonSeekingReader(fh).iter_messages():
                    t = topics.setdefault(
                        channel.topic,
                        {"type": schema.name if schema else "", "count": 0,
                         "encoding": channel.message_encoding},
                    )  # fmt: skip
                    t["count"] += 1
                    start = msg.log_time if start is None else min(start, msg.log_time)
                    end = msg.log_time if end is None else max(end, msg.log_time)
            except (McapError, EOFError, ValueError):
                truncated = True
    return {
        "files": files,
        "size": sum(f.stat().st_size for f in files),
        "topics": topics,
        "start_ns": start,
        "end_ns": end,
        "truncated": truncated,
    }


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n} B"


def _stamp(ns: int) -> str:
    dt = datetime.fromtimestamp(ns / 1e9, tz=UTC)
    return f"{dt.strftime('%b %e %Y %H:%M:%S')}.{ns % 10**9:09d} ({ns / 1e9:.9f})"


def format_bag_info(s: dict) -> str:
    """``ros2 bag info``'s layout."""
    label = 19
    lines = [
        f"{'Files:':<{label}}{s['files'][0].name}",
        *[f"{'':<{label}}{f.name}" for f in s["files"][1:]],
        f"{'Bag size:':<{label}}{_size(s['size'])}",
        f"{'Storage id:':<{label}}mcap",
    ]
    if s["start_ns"] is not None:
        dur = (s["end_ns"] - s["start_ns"]) / 1e9
        lines += [
            f"{'Duration:':<{label}}{dur:.9f}s",
            f"{'Start:':<{label}}{_stamp(s['start_ns'])}",
            f"{'End:':<{label}}{_stamp(s['end_ns'])}",
        ]
    total = sum(t["count"] for t in s["topics"].values())
    lines.append(f"{'Messages:':<{label}}{total}")
    first = True
    for name, t in sorted(s["topics"].items()):
        head = "Topic information: " if first else " " * label
        lines.append(
            f"{head}Topic: {name} | Type: {t['type']} | Count: {t['count']} | "
            f"Serialization Format: {t['encoding']}"
        )
        first = False
    if s["truncated"]:
        lines.append("(the file ends inside a record: read up to the last complete message)")
    return "\n".join(lines)


def cmd_bag_info(args: argparse.Namespace) -> int:
    try:
        print(format_bag_info(bag_summary(args.bag)))
    except FileNotFoundError as exc:
        print(f"ros2 bag info: {exc}", file=sys.stderr)
        return 1
    return 0


def cmd_bag_play(args: argparse.Namespace) -> int:
    from fcdl_sim.tools import play

    try:
        files = bag_files(args.bag)
    except FileNotFoundError as exc:
        print(f"ros2 bag play: {exc}", file=sys.stderr)
        return 1
    extra = ["--rate", str(args.rate)] + (["--topics", *args.topics] if args.topics else [])
    code = 0
    for f in files:
        code = play.main([str(f), *extra]) or code
    return code


# ---------------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ros2", description="ros2 verbs of this install")
    verbs = p.add_subparsers(dest="verb", metavar="verb")
    run = verbs.add_parser("run", help="run an installed executable")
    run.add_argument("package")
    run.add_argument("executable")
    run.add_argument("argv", nargs=argparse.REMAINDER)
    run.set_defaults(fn=cmd_run)

    topic = verbs.add_parser("topic", help="topics of the running graph").add_subparsers(
        dest="sub", metavar="sub", required=True
    )
    tl = topic.add_parser("list")
    tl.add_argument("-t", "--show-types", action="store_true")
    tl.set_defaults(fn=cmd_topic_list)
    ti = topic.add_parser("info")
    ti.add_argument("topic")
    ti.set_defaults(fn=cmd_topic_info)
    te = topic.add_parser("echo")
    te.add_argument("topic")
    te.add_argument("--once", action="store_true")
    te.add_argument("rest", nargs=argparse.REMAINDER)
    te.set_defaults(fn=cmd_topic_echo)
    th = topic.add_parser("hz")
    th.add_argument("topic")
    th.add_argument("-w", "--window", type=int, default=10000)
    th.set_defaults(fn=cmd_topic_hz)

    node = verbs.add_parser("node", help="nodes of the running graph").add_subparsers(
        dest="sub", metavar="sub", required=True
    )
    nl = node.add_parser("list")
    nl.set_defaults(fn=cmd_node_list)

    bag = verbs.add_parser("bag", help="recorded bags").add_subparsers(
        dest="sub", metavar="sub", required=True
    )
    bi = bag.add_parser("info")
    bi.add_argument("bag")
    bi.set_defaults(fn=cmd_bag_info)
    bp = bag.add_parser("play")
    bp.add_argument("bag")
    bp.add_argument("-r", "--rate", type=float, default=1.0)
    bp.add_argument("--topics", nargs="*")
    bp.set_defaults(fn=cmd_bag_play)
    return p


SUPPORTED = {"run": None, "topic": {"list", "info", "echo", "hz"}, "node": {"list"},
             "bag": {"info", "play"}}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Entry point (``ros2``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and not argv[0].startswith("-"):
        subs = SUPPORTED.get(argv[0], set())
        if argv[0] not in SUPPORTED or (
            subs is not None
            and len(argv) > 1
            and not argv[1].startswith("-")
            and argv[1] not in subs
        ):
            print(NOT_AVAILABLE.format(verb=" ".join(argv[:2])), file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "fn", None) is None:
        parser.print_help()
        return 0 if not argv else 2
    return int(args.fn(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
