"""MCAP in the rosbag2 layout: schemas, channel metadata, a writer and a reader.

No rclpy import: payloads are CDR bytes produced elsewhere (``serialize_message`` or raw
subscriptions). Layout (what ``ros2 bag play`` and Foxglove expect):

* header profile ``ros2``; one schema per type named ``pkg/msg/Type`` with encoding
  ``ros2msg`` and the full message text followed by each dependency (depth first, sorted,
  each once) after a line of 80 ``=`` and ``MSG: pkg/Type``;
* channels with ``message_encoding = "cdr"`` and metadata ``offered_qos_profiles`` (YAML,
  Jazzy string form) and ``topic_type_hash`` (``RIHS01_...``);
* ``finish()`` writes the summary with the Statistics record.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import IO, Any

import yaml
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from .topics import QosSpec, split_type_name

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}  # fmt: skip
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
SEPARATOR = "=" * 80


def share_dir(package: str) -> Path:
    """``share/<package>`` of an installed ROS package (ament index, AMENT_PREFIX_PATH)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except Exception:  # noqa: BLE001 - fall back to a plain search of the prefixes
        for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
            path = Path(prefix) / "share" / package
            if path.is_dir():
                return path
    raise FileNotFoundError(f"ROS package {package!r} not found on AMENT_PREFIX_PATH")


@cache
def msg_text(type_name: str) -> str:
    """The ``.msg`` definition text of ``pkg/msg/Type`` from the package's share dir."""
    pkg, kind, name = split_type_name(type_name)
    return (share_dir(pkg) / kind / f"{name}.msg").read_text()


def _field_types(text: str, package: str) -> list[str]:
    """Non-primitive field types (``pkg/Type``) referenced by a .msg text."""
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        field_type = line.split()[0]  # constants have primitive types: skipped below
        base = re.sub(r"\[.*\]$", "", field_type)
        base = re.sub(r"<=\d+$", "", base)
        if base in PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        if "/" not in base:
            base = f"{package}/{base}"
        out.append(base)
    return out


@cache
def schema_text(type_name: str) -> str:
    """Full ``ros2msg`` schema text of a message type (rosbag2 layout)."""
    pkg, _, name = split_type_name(type_name)
    seen: list[str] = []

    def visit(short: str) -> None:
        p, _, n = split_type_name(short)
        for dep in sorted(set(_field_types(msg_text(f"{p}/msg/{n}"), p))):
            if dep not in seen and dep != f"{pkg}/{name}":
                seen.append(dep)
                visit(dep)

    visit(f"{pkg}/{name}")
    parts = [msg_text(type_name).rstrip("\n")]
    for dep in seen:
        dp, _, dn = split_type_name(dep)
        parts.append(f"{SEPARATOR}\nMSG: {dp}/{dn}\n{msg_text(f'{dp}/msg/{dn}').rstrip()}")
    return "\n".join(parts) + "\n"


@cache
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type hash from ``share/<pkg>/msg/<Type>.json`` ('' if unknown)."""
    pkg, kind, name = split_type_name(type_name)
    path = share_dir(pkg) / kind / f"{name}.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return ""
    full = f"{pkg}/{kind}/{name}"
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


def qos_yaml(qos: QosSpec) -> str:
    """``offered_qos_profiles`` metadata (one-entry YAML list, Jazzy string form)."""
    entry = {
        "history": "keep_last",
        "depth": int(qos.depth),
        "reliability": qos.reliability,
        "durability": qos.durability,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }
    return yaml.safe_dump([entry], sort_keys=False)


def parse_qos_yaml(text: str) -> list[dict[str, Any]]:
    """Entries of an ``offered_qos_profiles`` string (empty list when absent/invalid)."""
    try:
        data = yaml.safe_load(text) if text else []
    except yaml.YAMLError:
        return []
    return [e for e in (data or []) if isinstance(e, dict)]


class RosMcapWriter:
    """Writes CDR messages of ROS topics to an MCAP file in the rosbag2 layout."""

    def __init__(self, path: str | os.PathLike[str], compression: str = "zstd") -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(
            compression, CompressionType.NONE
        )
        self._writer = Writer(self._stream, compression=comp)
        self._writer.start(profile="ros2", library="fcdl_sim.recorder")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None  # first and last log time (bag metadata)
        self.end_ns: int | None = None
        self.flushes = 0  # finished, flushed chunks
        self._finished = False

    def add_topic(self, topic: str, type_name: str, qos: QosSpec) -> int:
        """Register a channel (and its schema once per type); returns the channel id."""
        if topic in self._channels:
            return self._channels[topic]
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=schema_text(type_name).encode()
            )
        metadata = {"offered_qos_profiles": qos_yaml(qos), "topic_type_hash": type_hash(type_name)}
        cid = self._writer.register_channel(
            topic=topic,
            message_encoding="cdr",
            schema_id=self._schemas[type_name],
            metadata=metadata,
        )
        self._channels[topic] = cid
        self.counts[topic] = 0
        return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append one serialized message of a registered topic."""
        if self._finished:
            return
        seq = self.counts[topic]
        self._writer.add_message(
            self._channels[topic], log_time=int(log_time_ns), data=bytes(data),
            publish_time=int(publish_time_ns), sequence=seq,
        )  # fmt: skip
        self.counts[topic] = seq + 1
        t = int(log_time_ns)
        self.start_ns = t if self.start_ns is None else min(self.start_ns, t)
        self.end_ns = t if self.end_ns is None else max(self.end_ns, t)

    def flush(self) -> None:
        """Finish the chunk in progress and hand every byte to the OS (a SIGKILL after this
        loses nothing written so far; ``sync`` additionally survives a power cut)."""
        if self._finished:
            return
        self._writer.flush()
        self.flushes += 1

    def finish(self) -> None:
        """Write the summary (statistics, indexes) and close the file (idempotent)."""
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.finish()
        finally:
            self._stream.close()


@dataclass
class RecordedMessage:
    """One message of an MCAP log (raw CDR payload)."""

    topic: str
    type_name: str
    log_time: int
    publish_time: int
    data: bytes
    qos: list[dict[str, Any]]


def mcap_files(path: str | os.PathLike[str]) -> list[Path]:
    """The MCAP file(s) of ``path``: the file itself, or the files of a rosbag2 bag
    directory (``metadata.yaml``'s ``relative_file_paths``, else every ``*.mcap`` in it)."""
    p = Path(path)
    if not p.is_dir():
        return [p]
    meta = p / "metadata.yaml"
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [p / Path(x).name for x in info["relative_file_paths"]]
            if files and all(f.is_file() for f in files):
                return files
        except (yaml.YAMLError, KeyError, TypeError):
            pass
    files = sorted(p.glob("*.mcap"))
    if not files:
        raise FileNotFoundError(f"{p}: no metadata.yaml and no .mcap file in the directory")
    return files


def mcap_file(path: str | os.PathLike[str]) -> Path:
    """The single MCAP file of a file path or a one-file bag directory."""
    files = mcap_files(path)
    if len(files) != 1:
        raise ValueError(f"{path}: {len(files)} MCAP files; expected one")
    return files[0]


def iter_raw(
    path: str | os.PathLike[str], topics: list[str] | None = None
) -> Iterator[RecordedMessage]:
    """Messages of an MCAP log (a file or a bag directory) in log-time order, undecoded."""
    with open(mcap_file(path), "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=topics, log_time_order=True):
            yield RecordedMessage(
                topic=channel.topic,
                type_name=schema.name if schema is not None else "",
                log_time=message.log_time,
                publish_time=message.publish_time,
                data=message.data,
                qos=parse_qos_yaml(channel.metadata.get("offered_qos_profiles", "")),
            )


def iter_decoded(
    path: str | os.PathLike[str], topics: list[str] | None = None
) -> Iterator[tuple[str, Any]]:
    """``(topic, message)`` pairs decoded with mcap_ros2 (no rclpy needed)."""
    from mcap_ros2.decoder import DecoderFactory

    with open(mcap_file(path), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(
            topics=topics, log_time_order=True
        ):
            yield channel.topic, decoded


def summarize(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Counts, QoS and per-episode returns of an fcdl MCAP log (mcap_ros2 decoding only).

    Returns ``{"profile", "counts": {topic: n}, "statistics": {topic: n}, "qos": {topic:
    [entries]}, "type_hash": {topic: str}, "schemas": {topic: name}, "returns": [float],
    "actions": [[episode, step, discrete...]], "codes": [int]}``.
    """
    out: dict[str, Any] = {"counts": {}, "statistics": {}, "qos": {}, "type_hash": {},
                           "schemas": {}, "returns": [], "actions": [], "codes": []}  # fmt: skip
    with open(mcap_file(path), "rb") as f:
        reader = make_reader(f)
        out["profile"] = reader.get_header().profile
        summary = reader.get_summary()
        if summary is not None:
            for cid, ch in summary.channels.items():
                out["qos"][ch.topic] = parse_qos_yaml(ch.metadata.get("offered_qos_profiles", ""))
                out["type_hash"][ch.topic] = ch.metadata.get("topic_type_hash", "")
                schema = summary.schemas.get(ch.schema_id)
                out["schemas"][ch.topic] = schema.name if schema is not None else ""
                if summary.statistics is not None:
                    n = summary.statistics.channel_message_counts.get(cid, 0)
                    out["statistics"][ch.topic] = int(n)
    returns: dict[int, float] = {}
    for topic, msg in iter_decoded(path):
        out["counts"][topic] = out["counts"].get(topic, 0) + 1
        if topic == "/state":
            ep = int(msg.episode)
            returns[ep] = returns.get(ep, 0.0) + (float(msg.reward) if msg.step > 0 else 0.0)
        elif topic == "/action":
            out["actions"].append([int(msg.episode), int(msg.step), *map(int, msg.discrete)])
        elif topic == "/lcg":
            out["codes"].append(int(msg.code))
    out["returns"] = [returns[k] for k in sorted(returns)]
    return out
