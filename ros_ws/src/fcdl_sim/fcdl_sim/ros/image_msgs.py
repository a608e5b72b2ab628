"""``sensor_msgs/Image`` messages of the LCG images (layout: :mod:`fcdl_sim.ros.lcg_image`)."""

from __future__ import annotations

import array

import numpy as np
from sensor_msgs.msg import Image

from .lcg_image import ENCODING


def image_msg(pixels: np.ndarray) -> Image:
    """An ``rgb8`` ``Image`` of ``uint8 [H, W, 3]`` pixels (header left for the caller)."""
    img = np.ascontiguousarray(pixels, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected pixels [H, W, 3], got {img.shape}")
    msg = Image()
    msg.height, msg.width = int(img.shape[0]), int(img.shape[1])
    msg.encoding = ENCODING
    msg.is_bigendian = 0
    msg.step = 3 * msg.width
    data = array.array("B")
    data.frombytes(img.tobytes())
    msg.data = data  # array.array: rclpy's fast path for uint8[]
    return msg
