"""Recorder node: writes the fcdl topics to a rosbag2 bag (MCAP storage).

Parameters: ``output`` (the bag directory, ``<output>/metadata.yaml`` +
``<output>/<name>_0.mcap``; empty -> ``runs/record/<UTC time>``; with ``layout: file`` the
path of a single ``.mcap``), ``topics`` (names from the fcdl topic table), ``compression``
(``zstd``, ``lz4``, ``none``), ``flush_period`` (seconds between finished, flushed chunks:
a SIGKILL loses at most that much; recover the bag with ``reindex``), ``queue_depth``.
Subscriptions are raw (CDR bytes are written as received) with each topic's own QoS, so the
latched topics are received even when published before the recorder started. The file is
finished (summary + statistics, final ``metadata.yaml``) on SIGINT/SIGTERM.

Every topic of the table is recorded by default, the standard ones (``/lcg/image``,
``/scene/*``, ``/diagnostics``) included; a topic nobody publishes (``/scene/*`` on
Chemical) is a channel without messages. The recorder's own ``/diagnostics``
(``DIAGNOSTIC_KEYS["recorder"]``) go out every ``diagnostics_period`` s.
"""

from __future__ import annotations

import functools
import os
import time
from datetime import UTC, datetime
from pathlib import Path

from rclpy.node import Node

from fcdl_sim.ros import qos as fq
from fcdl_sim.ros.bag import BagWriter, check_output_dir
from fcdl_sim.ros.diagnostics import DiagnosticsTimer
from fcdl_sim.ros.health import DIAGNOSTICS_CHECK, DIAGNOSTICS_PERIOD, OK, Health, RateMeter
from fcdl_sim.ros.mcap_io import RosMcapWriter
from fcdl_sim.ros.node_utils import ParameterError, declare, run_node
from fcdl_sim.ros.topics import TOPICS, QosSpec

DEFAULTS = {
    "output": "",
    "layout": "bag",
    "topics": list(TOPICS),
    "compression": "zstd",
    "queue_depth": 1000,
    "flush_period": 1.0,
    "diagnostics_period": DIAGNOSTICS_PERIOD,  # seconds between /diagnostics (0: off)
}
CHECKS = {
    "layout": (lambda v: v in ("bag", "file"), "bag (rosbag2 directory) or file (one .mcap)"),
    "topics": (
        lambda v: len(v) > 0 and all(t in TOPICS for t in v),
        f"a non-empty list of {list(TOPICS)}",
    ),
    "compression": (lambda v: v in ("zstd", "lz4", "none"), "zstd, lz4 or none"),
    "queue_depth": (lambda v: v >= 1, ">= 1"),
    "flush_period": (lambda v: 0.0 < v <= 60.0, "in (0, 60] seconds"),
    "diagnostics_period": DIAGNOSTICS_CHECK,
}


def output_path(p: dict) -> Path:
    """The bag directory (or ``.mcap`` file) to write; ``ParameterError`` when unusable."""
    out = p["output"] or str(Path("runs/record") / datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ"))
    path = Path(out)
    try:
        if p["layout"] == "bag":
            check_output_dir(path)
        elif path.is_dir():
            raise ValueError(f"{out!r} is a directory (layout file needs a file path)")
        probe_dir = path if p["layout"] == "bag" else path.parent
        probe_dir.mkdir(parents=True, exist_ok=True)
        probe = probe_dir / f".recorder-probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except (OSError, ValueError) as exc:
        raise ParameterError(f"parameter 'output': cannot record to {out!r}: {exc}") from None
    return path


class RecorderNode(Node):
    """Subscribes to fcdl topics (raw) and appends every message to an MCAP writer."""

    def __init__(self) -> None:
        super().__init__("recorder")
        p = declare(self, DEFAULTS, CHECKS)
        self.path = output_path(p)
        try:
            if p["layout"] == "bag":
                self.writer: BagWriter | RosMcapWriter = BagWriter(
                    self.path, p["compression"], float(p["flush_period"])
                )
            else:
                self.writer = RosMcapWriter(self.path, compression=p["compression"])
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameter 'output': cannot record to {str(self.path)!r}: "
                                 f"{exc}") from None  # fmt: skip
        self.flush_period = float(p["flush_period"])
        self._last_flush = time.monotonic()
        self._subs = []
        for topic in p["topics"]:
            info = TOPICS[topic]
            self.writer.add_topic(topic, info.type_name, info.qos)
            # same reliability/durability as offered, but a deep reader queue: a latched topic
            # (writer depth 1) still delivers every new sample, and a busy recorder drops none
            sub_qos = fq.profile(
                QosSpec(
                    depth=int(p["queue_depth"]),
                    reliable=info.qos.reliable,
                    transient_local=info.qos.transient_local,
                )
            )
            msg_type = _import_type(info.type_name)
            self._subs.append(
                self.create_subscription(
                    msg_type, topic, functools.partial(self._on_message, topic), sub_qos, raw=True
                )
            )
        if isinstance(self.writer, BagWriter):
            self.writer.flush()  # the header is on disk before the first message
        # quiet periods too: whatever arrived is on disk within flush_period
        self._flush_timer = self.create_timer(self.flush_period / 2, self._flush)
        self.topics = list(p["topics"])
        self._rate = RateMeter()
        self.diagnostics = DiagnosticsTimer(
            self, "recorder", self.health, float(p["diagnostics_period"])
        )
        self.get_logger().info(
            f"recording {p['topics']} to {self.path} (flushed every {self.flush_period:g} s)"
        )

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        """One message: ``info`` is rclpy's message info (``info`` has no default, so rclpy
        passes it: a callback it can call with the message alone gets none)."""
        received = time.time_ns()
        sent = int(info.get("source_timestamp", 0)) if isinstance(info, dict) else 0
        self.writer.write(topic, data, log_time_ns=received, publish_time_ns=sent or received)
        self._flush()

    def _flush(self) -> None:
        """Finish and flush the chunk in progress once ``flush_period`` has passed."""
        if isinstance(self.writer, BagWriter):
            self.writer.maybe_flush()
            return
        now = time.monotonic()
        if now - self._last_flush >= self.flush_period:
            self._last_flush = now
            self.writer.flush()

    def health(self) -> Health:
        """The values of ``/diagnostics`` (``DIAGNOSTIC_KEYS["recorder"]``)."""
        counts = dict(self.writer.counts)
        total = sum(counts.values())
        try:
            size: int | None = os.path.getsize(self.writer.path)
        except OSError:
            size = None
        return Health(OK, f"recording to {self.path}", {
            "output": str(self.path),
            "topics": self.topics,
            "messages": total,
            "message_rate_hz": self._rate.rate(total),
            "messages_per_topic": " ".join(f"{t}={n}" for t, n in counts.items()),
            "flushes": self.writer.flushes,
            "file_bytes": size,
        })  # fmt: skip

    def close(self) -> None:
        """Finish the bag (MCAP summary + statistics, final metadata.yaml)."""
        self.writer.finish()
        counts = ", ".join(f"{t}: {n}" for t, n in self.writer.counts.items())
        print(f"[recorder] wrote {self.path} ({counts})", flush=True)


def _import_type(type_name: str) -> type:
    import importlib

    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def main(args: list[str] | None = None) -> int:
    """Entry point (``recorder``)."""
    return run_node(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
