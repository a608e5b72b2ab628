"""rosbag2 bag directories around the MCAP writer, and recovery of a killed recording.

No rclpy import. Layout (what ``ros2 bag record -s mcap -o NAME`` makes): a directory
``NAME/`` with ``metadata.yaml`` (``rosbag2_bagfile_information``, version 9) and
``NAME_0.mcap``. :class:`BagWriter` writes ``metadata.yaml`` when it opens the bag (no
messages yet) and again on :meth:`BagWriter.finish`; in between it finishes and flushes a chunk
at least every ``flush_period`` seconds, so a killed recorder leaves a file whose finished
chunks are intact. :func:`reindex` (the ``reindex`` tool) turns such a file into a finished
MCAP (summary, statistics, indexes) and rewrites ``metadata.yaml`` from what the files hold,
the way ``ros2 bag reindex`` rebuilds a bag's metadata.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .mcap_io import RosMcapWriter, parse_qos_yaml
from .topics import QosSpec

METADATA = "metadata.yaml"
BAG_VERSION = 9  # rosbag2 Jazzy


def bag_file_name(bag_dir: Path) -> str:
    """``<name>_0.mcap`` of a bag directory (a trailing ``.mcap`` of the name is dropped)."""
    name = bag_dir.name[:-5] if bag_dir.name.endswith(".mcap") else bag_dir.name
    return f"{name or 'bag'}_0.mcap"


def check_output_dir(bag_dir: Path) -> None:
    """Raise ``ValueError`` (why) unless ``bag_dir`` can become a new bag directory."""
    if bag_dir.exists() and not bag_dir.is_dir():
        raise ValueError(f"{str(bag_dir)!r} exists and is not a directory")
    if bag_dir.is_dir() and any(bag_dir.iterdir()):
        raise ValueError(f"{str(bag_dir)!r} exists and is not empty (bags are never overwritten)")


@dataclass
class TopicEntry:
    """One topic of a bag's metadata."""

    name: str
    type_name: str
    qos_yaml: str
    type_hash: str
    count: int


def metadata_dict(files: list[dict[str, Any]], topics: list[TopicEntry]) -> dict[str, Any]:
    """The ``metadata.yaml`` content; ``files``: ``{"path", "start", "end", "count"}``."""
    starts = [f["start"] for f in files if f["count"]]
    ends = [f["end"] for f in files if f["count"]]
    start = min(starts) if starts else 0
    duration = (max(ends) - start) if ends else 0
    return {
        "rosbag2_bagfile_information": {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": int(duration)},
            "starting_time": {"nanoseconds_since_epoch": int(start)},
            "message_count": int(sum(f["count"] for f in files)),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": parse_qos_yaml(t.qos_yaml),
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": int(t.count),
                }
                for t in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f["path"] for f in files],
            "files": [
                {
                    "path": f["path"],
                    "starting_time": {"nanoseconds_since_epoch": int(f["start"])},
                    "duration": {"nanoseconds": int(f["end"] - f["start"])},
                    "message_count": int(f["count"]),
                }
                for f in files
            ],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
    }


def write_metadata(bag_dir: Path, content: dict[str, Any]) -> None:
    """Write ``metadata.yaml`` atomically (temporary file + rename)."""
    tmp = bag_dir / f".{METADATA}.tmp"
    tmp.write_text(yaml.safe_dump(content, sort_keys=False))
    os.replace(tmp, bag_dir / METADATA)


class BagWriter:
    """A rosbag2 bag directory with one MCAP file, flushed every ``flush_period`` seconds."""

    def __init__(self, bag_dir: str | os.PathLike[str], compression: str = "zstd",
                 flush_period: float = 1.0) -> None:  # fmt: skip
        self.bag_dir = Path(bag_dir)
        check_output_dir(self.bag_dir)
        self.bag_dir.mkdir(parents=True, exist_ok=True)
        self.file_name = bag_file_name(self.bag_dir)
        self.path = self.bag_dir / self.file_name
        self.mcap = RosMcapWriter(self.path, compression=compression)
        self.flush_period = float(flush_period)
        self._topics: dict[str, TopicEntry] = {}
        self._last_flush = time.monotonic()
        self.flushes = 0

    @property
    def counts(self) -> dict[str, int]:
        return self.mcap.counts

    def add_topic(self, topic: str, type_name: str, qos: QosSpec) -> None:
        """Register a topic (channel + schema) and rewrite ``metadata.yaml``."""
        from .mcap_io import qos_yaml, type_hash

        self.mcap.add_topic(topic, type_name, qos)
        self._topics[topic] = TopicEntry(topic, type_name, qos_yaml(qos), type_hash(type_name), 0)
        self._write_metadata()
        self.flush()  # header, schemas and channels reach the file at once

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int) -> None:
        """Append a message (call :meth:`maybe_flush` after it and from a timer)."""
        self.mcap.write(topic, data, log_time_ns, publish_time_ns)

    def maybe_flush(self) -> bool:
        """Flush if ``flush_period`` has passed since the last flush."""
        if time.monotonic() - self._last_flush < self.flush_period:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Finish the chunk in progress and hand the bytes to the OS."""
        self.mcap.flush()
        self._last_flush = time.monotonic()
        self.flushes += 1

    def finish(self) -> None:
        """Finish the MCAP (summary) and write the final ``metadata.yaml`` (idempotent)."""
        self.mcap.finish()
        self._write_metadata()

    def _write_metadata(self) -> None:
        for t, entry in self._topics.items():
            entry.count = self.mcap.counts.get(t, 0)
        m = self.mcap
        n = sum(m.counts.values())
        files = [{"path": self.file_name, "start": m.start_ns or 0, "end": m.end_ns or 0,
                  "count": n}]  # fmt: skip
        write_metadata(self.bag_dir, metadata_dict(files, list(self._topics.values())))


# ------------------------------------------------------------------------ recovery
def is_finished(path: Path) -> bool:
    """Whether an MCAP file ends with a valid footer and magic (i.e. was finished)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 8 + 37:
                return False
            f.seek(-37, os.SEEK_END)
            tail = f.read()
        return tail[-8:] == b"\x89MCAP0\r\n" and tail[0] == 0x02
    except OSError:
        return False


@dataclass
class Recovered:
    """What :func:`recover_mcap` read from one file."""

    path: Path
    messages: int
    truncated: bool  # the file ended in the middle of a record (a killed writer)


def read_records(path: Path) -> tuple[list[Any], bool]:
    """Every complete record of an MCAP file (chunks opened), and whether it was cut short."""
    records: list[Any] = []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                records.append(rec)
                if isinstance(rec, Footer):
                    return records, False
        except (McapError, EOFError, ValueError, OSError, RuntimeError, IndexError):
            # a record cut off by the kill: what came before it is intact
            return records, True
        except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors of a chunk cut in half
            if "compress" in type(exc).__name__.lower() or "frame" in str(exc).lower():
                return records, True
            raise
    return records, True


def recover_mcap(path: Path, compression: str = "zstd") -> Recovered:
    """Rewrite an unfinished MCAP file as a finished one with every complete message."""
    records, truncated = read_records(path)
    if not records:
        raise ValueError(f"{path}: not an MCAP file (no header)")
    header = records[0]
    comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}.get(
        compression, CompressionType.NONE
    )
    tmp = path.with_name(f".{path.name}.reindex")
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    n = 0
    with open(tmp, "wb") as out:
        w = Writer(out, compression=comp)
        w.start(profile=getattr(header, "profile", "ros2"),
                library=getattr(header, "library", "") or "fcdl_sim.reindex")  # fmt: skip
        pending: list[Channel] = []
        for rec in records[1:]:
            if isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                pending.append(rec)
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                w.add_message(channel_ids[rec.channel_id], log_time=rec.log_time,
                              data=rec.data, publish_time=rec.publish_time,
                              sequence=rec.sequence)  # fmt: skip
                n += 1
            for ch in [c for c in pending if c.schema_id in schema_ids or c.schema_id == 0]:
                channel_ids[ch.id] = w.register_channel(
                    topic=ch.topic, message_encoding=ch.message_encoding,
                    schema_id=schema_ids.get(ch.schema_id, 0), metadata=dict(ch.metadata),
                )  # fmt: skip
                pending.remove(ch)
        w.finish()
    os.replace(tmp, path)
    return Recovered(path, n, truncated)


def file_summary(path: Path) -> tuple[dict[str, Any], dict[str, TopicEntry]]:
    """Metadata entry (path, times, count) and per-topic entries of a finished MCAP file."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise ValueError(f"{path}: finished MCAP without statistics")
    st = summary.statistics
    topics: dict[str, TopicEntry] = {}
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        topics[ch.topic] = TopicEntry(
            ch.topic, schema.name if schema else "", ch.metadata.get("offered_qos_profiles", ""),
            ch.metadata.get("topic_type_hash", ""), int(st.channel_message_counts.get(cid, 0)),
        )  # fmt: skip
    entry = {"path": path.name, "start": int(st.message_start_time),
             "end": int(st.message_end_time), "count": int(st.message_count)}  # fmt: skip
    return entry, topics


def reindex(bag_dir: str | os.PathLike[str], compression: str = "zstd") -> list[Recovered]:
    """Finish every unfinished MCAP file of a bag directory and rewrite ``metadata.yaml``.

    Returns what was recovered from each unfinished file (finished files are left as they
    are). Raises ``ValueError``/``OSError`` on a directory without MCAP files.
    """
    bag = Path(bag_dir)
    files = sorted(bag.glob("*.mcap"))
    if not bag.is_dir() or not files:
        raise ValueError(f"{bag}: not a bag directory with .mcap files")
    recovered = [recover_mcap(p, compression) for p in files if not is_finished(p)]
    entries: list[dict[str, Any]] = []
    topics: dict[str, TopicEntry] = {}
    for p in files:
        entry, per_topic = file_summary(p)
        entries.append(entry)
        for name, t in per_topic.items():
            if name in topics:
                topics[name].count += t.count
            else:
                topics[name] = t
    write_metadata(bag, metadata_dict(entries, list(topics.values())))
    return recovered
