"""``sensor_msgs/Image`` messages of the LCG images (layout: :mod:`fcdl_sim.ros.lcg_image`)."""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import Image

from .convert import as_array
from .lcg_image import to_raw


def image_msg(pixels: np.ndarray) -> Image:
    """An ``rgb8`` ``Image`` of ``uint8 [H, W, 3]`` pixels (header left for the caller)."""
    raw = to_raw(pixels)
    msg = Image()
    msg.height, msg.width = raw.height, raw.width
    msg.encoding = raw.encoding
    msg.is_bigendian = 0
    msg.step = raw.step
    msg.data = as_array(np.frombuffer(raw.data, dtype=np.uint8), np.uint8)
    return msg
