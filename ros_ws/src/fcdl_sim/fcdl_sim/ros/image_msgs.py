"""``sensor_msgs/Image`` messages of the LCG images (layout: :mod:`fcdl_sim.ros.lcg_image`)."""

from __future__ import annotations

import array
from collections import OrderedDict

import numpy as np
from sensor_msgs.msg import Image

from .lcg_image import ENCODING, render


def _image(height: int, width: int, data: array.array) -> Image:
    msg = Image()
    msg.height, msg.width = height, width
    msg.encoding = ENCODING
    msg.is_bigendian = 0
    msg.step = 3 * width
    msg.data = data  # array.array: rclpy's fast path for uint8[]
    return msg


def image_msg(pixels: np.ndarray) -> Image:
    """An ``rgb8`` ``Image`` of ``uint8 [H, W, 3]`` pixels (header left for the caller)."""
    img = np.ascontiguousarray(pixels, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected pixels [H, W, 3], got {img.shape}")
    data = array.array("B")
    data.frombytes(img.tobytes())
    return _image(int(img.shape[0]), int(img.shape[1]), data)


class GraphImages:
    """``Image`` messages of adjacencies, each distinct graph rendered once (the last
    ``size`` graphs are kept): a codebook model shows at most K graphs, so after the first
    steps a message costs no rendering. Messages share the pixel buffer of their graph;
    nothing here or in rclpy writes to it."""

    def __init__(self, size: int = 64) -> None:
        self.size = int(size)
        self._data: OrderedDict[tuple, tuple[int, int, array.array]] = OrderedDict()
        self.rendered = 0

    def message(self, adjacency: np.ndarray) -> Image:
        """The ``/lcg/image`` of one adjacency ``[N, N+M]`` (header left for the caller)."""
        adj = np.asarray(adjacency).astype(bool)
        key = (adj.shape, adj.tobytes())
        entry = self._data.get(key)
        if entry is None:
            msg = image_msg(render(adj))
            self.rendered += 1
            self._data[key] = (msg.height, msg.width, msg.data)
            while len(self._data) > self.size:
                self._data.popitem(last=False)
            return msg
        self._data.move_to_end(key)
        return _image(*entry)
