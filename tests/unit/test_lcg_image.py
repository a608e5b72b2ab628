"""The adjacency image of ``/lcg/image`` (``fcdl_sim.ros.lcg_image``): exact round trips for
every graph shape used here, distinct edge and non-edge cells, and clear errors on images
that are not such a rendering."""

from __future__ import annotations

import numpy as np
import pytest
from fcdl_sim.ros import lcg_image as li


@pytest.mark.parametrize("shape", [(1, 1), (5, 6), (10, 11), (10, 20), (3, 3)])
def test_render_read_round_trip(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    for _ in range(5):
        adj = rng.random(shape) < 0.4
        img = li.render(adj)
        n, c = shape
        assert img.shape == (n * li.CELL + 1, c * li.CELL + 1, 3) and img.dtype == np.uint8
        assert np.array_equal(li.read(img), adj)
        assert np.array_equal(li.decode(li.to_raw(img)), adj)


def test_edges_are_dark_cells_coloured_by_input_kind() -> None:
    adj = np.zeros((2, 3), bool)
    adj[0, 0] = adj[1, 2] = True  # a state input and the action input
    img = li.render(adj)
    centre = li.CELL // 2
    cell = lambda r, c: tuple(img[r * li.CELL + centre, c * li.CELL + centre])  # noqa: E731
    assert cell(0, 0) == li.STATE_EDGE and cell(1, 2) == li.ACTION_EDGE
    assert cell(0, 1) == cell(1, 0) == cell(0, 2) == li.BACKGROUND
    assert tuple(img[0, 0]) == tuple(img[li.CELL, 5]) == li.GRID

    def luminance(rgb: tuple) -> float:
        return 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]

    assert max(luminance(li.STATE_EDGE), luminance(li.ACTION_EDGE)) < 128 < luminance(li.GRID)


def test_mosaic_round_trip_in_code_order() -> None:
    rng = np.random.default_rng(0)
    for k in (1, 2, 5, 8, 16):
        graphs = rng.random((k, 10, 11)) < 0.3
        img = li.render_mosaic(graphs)
        assert np.array_equal(li.read_mosaic(img, k), graphs)
    four = li.render_mosaic(rng.random((4, 5, 6)) < 0.5)
    with pytest.raises(ValueError, match="tile 3 of a mosaic of 3 tiles is not empty"):
        li.read_mosaic(four, 3)
    with pytest.raises(ValueError, match="no mosaic"):
        li.read_mosaic(four, 5)


def test_message_fields_and_decoding_of_bytes_or_arrays() -> None:
    import array

    adj = np.eye(4, 5, dtype=bool)
    raw = li.to_raw(li.render(adj))
    assert (raw.encoding, raw.step) == ("rgb8", 3 * raw.width)
    assert len(raw.data) == raw.height * raw.step
    from types import SimpleNamespace

    # rclpy gives array.array data, mcap_ros2 bytes
    for data in (raw.data, array.array("B", raw.data), list(raw.data)):
        msg = SimpleNamespace(**{**raw.__dict__, "data": data})
        assert np.array_equal(li.decode(msg), adj)


@pytest.mark.parametrize(
    ("change", "error"),
    [
        (lambda m: setattr(m, "encoding", "mono8"), "encoding"),
        (lambda m: setattr(m, "step", m.step + 1), "step"),
        (lambda m: setattr(m, "data", m.data[:-3]), "bytes"),
    ],
)
def test_bad_messages_name_the_field(change, error: str) -> None:  # noqa: ANN001
    from types import SimpleNamespace

    raw = li.to_raw(li.render(np.ones((3, 4), bool)))
    msg = SimpleNamespace(**raw.__dict__)
    change(msg)
    with pytest.raises(ValueError, match=error):
        li.decode(msg)


def test_images_that_are_no_rendering_are_refused() -> None:
    img = li.render(np.eye(3, 4, dtype=bool))
    with pytest.raises(ValueError, match="grid of"):
        li.read(img[:-1])
    with pytest.raises(ValueError, match="grid of"):
        li.read(li.render(np.eye(3, 4, dtype=bool), cell=5))  # another cell size
    smudged = img.copy()
    smudged[li.CELL + 2, li.CELL + 3] = (0, 0, 0)
    with pytest.raises(ValueError, match=r"cell \(1, 1\) is not one colour"):
        li.read(smudged)
    wrong = img.copy()
    wrong[1 : li.CELL, 3 * li.CELL + 1 : 4 * li.CELL] = li.STATE_EDGE  # state colour, action col
    with pytest.raises(ValueError, match=r"cell \(0, 3\).*neither edge nor empty"):
        li.read(wrong)
    no_grid = img.copy()
    no_grid[0] = li.BACKGROUND
    with pytest.raises(ValueError, match="grid lines"):
        li.read(no_grid)
    with pytest.raises(ValueError, match="N, N\\+M"):
        li.render(np.ones((4, 3), bool))
    with pytest.raises(ValueError, match="columns"):
        li.read(np.full((4 * li.CELL + 1, 3 * li.CELL + 1, 3), li.GRID, np.uint8))


def test_graph_images_render_each_distinct_graph_once() -> None:
    pytest.importorskip("sensor_msgs.msg", reason="source scripts/env.sh")
    from fcdl_sim.ros.image_msgs import GraphImages
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image

    rng = np.random.default_rng(1)
    graphs = [rng.random((10, 11)) < 0.5 for _ in range(5)]
    cache = GraphImages(size=8)
    for i in range(20):
        msg = cache.message(graphs[i % 5])
        msg.header.stamp.sec = i  # every message has its own header
        back = deserialize_message(serialize_message(msg), Image)
        assert back.header.stamp.sec == i
        assert np.array_equal(li.decode(back), graphs[i % 5])
    assert cache.rendered == 5
    small = GraphImages(size=3)  # 5 graphs in turn through 3 places: always rendered anew
    for i in range(10):
        assert np.array_equal(li.decode(small.message(graphs[i % 5])), graphs[i % 5])
    assert small.rendered == 10
