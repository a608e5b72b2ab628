"""Write the recorded LCG images of a run as PNG files: ``python -m fcdl_model.tools.lcg_png
BAG [--out DIR]``.

``lcg_last_step.png``: the last ``/lcg/image`` of the bag (the graph of the run's last
step); ``lcg_codes.png``: the last ``/lcg/codes/image`` (every code's graph), when the bag
has one. The PNGs hold exactly the message's pixels (RGB, plus an opaque alpha channel),
read with mcap_ros2 (no rclpy, no ROS graph).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.image as mpimg  # noqa: E402
import numpy as np  # noqa: E402

PNGS = {"/lcg/image": "lcg_last_step.png", "/lcg/codes/image": "lcg_codes.png"}


def last_images(bag: str | Path) -> dict[str, np.ndarray]:
    """Pixels ``uint8 [H, W, 3]`` of the last message of each image topic in the bag."""
    from fcdl_sim.ros.lcg_image import pixels_of
    from fcdl_sim.ros.mcap_io import iter_decoded

    last: dict[str, object] = {}
    for topic, msg in iter_decoded(bag, topics=list(PNGS)):
        last[topic] = msg
    return {topic: pixels_of(msg) for topic, msg in last.items()}


def write_pngs(bag: str | Path, out_dir: str | Path) -> dict[str, Path]:
    """Write the PNGs of :data:`PNGS` found in the bag; ``{topic: path}``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {}
    for topic, pixels in last_images(bag).items():
        path = out / PNGS[topic]
        mpimg.imsave(path, pixels)
        written[topic] = path
    return written


def main(argv: list[str] | None = None) -> int:
    """Entry point: write the PNGs next to the bag (``<bag>_plots``) or into ``--out``."""
    ap = argparse.ArgumentParser(prog="lcg_png", description=__doc__.splitlines()[0])
    ap.add_argument("bag", help="bag directory or .mcap file")
    ap.add_argument("--out", default="", help="output folder (default: <bag>_plots)")
    args = ap.parse_args(argv)
    bag = Path(args.bag)
    written = write_pngs(bag, args.out or bag.with_name(bag.stem + "_plots"))
    if not written:
        print(f"lcg_png: {bag} has no /lcg/image or /lcg/codes/image messages")
        return 1
    for topic, path in written.items():
        print(f"{topic}: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
