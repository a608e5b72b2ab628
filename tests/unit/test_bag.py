"""rosbag2 bag directories: layout, periodic flushes, reindex of a killed recording, and the
readers (ours, ``mcap``, ``rosbags``) on the result. A killed writer is simulated by copying
the bag while the writer is still open (what a SIGKILL leaves on disk)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("ament_index_python", reason="source scripts/env.sh")
from fcdl_sim.ros.bag import BagWriter, bag_file_name, is_finished, reindex  # noqa: E402
from fcdl_sim.ros.mcap_io import iter_raw, mcap_file  # noqa: E402
from fcdl_sim.ros.topics import STREAM_QOS  # noqa: E402

TYPE = "std_msgs/msg/String"


def _cdr_string(text: str) -> bytes:
    raw = text.encode() + b"\0"
    return b"\x00\x01\x00\x00" + len(raw).to_bytes(4, "little") + raw


def _write(bag: BagWriter, start: int, n: int) -> None:
    for i in range(start, start + n):
        bag.write("/chatter", _cdr_string(f"m{i}"), log_time_ns=1_000 + i, publish_time_ns=i)


def _rosbags_texts(bag_dir: Path) -> list[str]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag_dir) as reader:
        return [store.deserialize_cdr(raw, c.msgtype).data for c, _t, raw in reader.messages()]


def test_layout_and_finished_bag_reads_everywhere(tmp_path: Path) -> None:
    bag_dir = tmp_path / "run.mcap"
    bag = BagWriter(bag_dir, flush_period=1.0)
    bag.add_topic("/chatter", TYPE, STREAM_QOS)
    assert (bag_dir / "metadata.yaml").is_file()
    _write(bag, 0, 5)
    bag.finish()
    assert bag_file_name(bag_dir) == "run_0.mcap"
    assert mcap_file(bag_dir) == bag_dir / "run_0.mcap" and is_finished(bag_dir / "run_0.mcap")
    assert [m.publish_time for m in iter_raw(bag_dir)] == list(range(5))
    assert _rosbags_texts(bag_dir) == [f"m{i}" for i in range(5)]


def test_killed_bag_keeps_flushed_chunks_and_reindex_recovers(tmp_path: Path) -> None:
    bag_dir = tmp_path / "live"
    bag = BagWriter(bag_dir, compression="zstd", flush_period=1.0)
    bag.add_topic("/chatter", TYPE, STREAM_QOS)
    _write(bag, 0, 7)
    bag.flush()  # what the recorder's timer does every flush_period
    _write(bag, 7, 3)  # in flight: lost by the kill
    killed = tmp_path / "killed"
    shutil.copytree(bag_dir, killed)  # the state a SIGKILL leaves
    bag.finish()
    f = killed / "live_0.mcap"
    assert f.stat().st_size > 0 and not is_finished(f)
    with pytest.raises(Exception):  # noqa: B017 - rosbags refuses a file without footer
        _rosbags_texts(killed)
    recovered = reindex(killed)
    assert [r.messages for r in recovered] == [7]
    assert is_finished(f)
    assert [m.publish_time for m in iter_raw(killed)] == list(range(7))
    assert _rosbags_texts(killed) == [f"m{i}" for i in range(7)]
    assert reindex(killed) == []  # a finished bag is left as it is


def test_existing_bag_is_never_overwritten(tmp_path: Path) -> None:
    bag_dir = tmp_path / "b"
    BagWriter(bag_dir).finish()
    with pytest.raises(ValueError, match="not empty"):
        BagWriter(bag_dir)
    (tmp_path / "plain").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        BagWriter(tmp_path / "plain")
