"""What a viewer draws of the Magnetic scene, from one flat state. Pure numpy (no robosuite,
no mujoco, no ROS): ``sim_node`` turns it into ``/scene/markers`` and ``/scene/poses``, and
it works as well on recorded ``/state`` messages.

Bodies, in this order (also the order of ``/scene/poses``): the ball (a sphere on the table
top, its colour), the box (a cube on the table top, its colour), the end-effector (a small
sphere); then the table. When magnetism acts (both objects red, so the force of
:func:`.scene.magnetic_force` is non-zero) :attr:`SceneView.magnet` is the segment from the
ball to the box, along which the ball is pulled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import scene
from .spec import BALL_COLOR_COLS, BALL_POS_COLS, BOX_COLOR_COLS, BOX_POS_COLS, EE_POS_COLS
from .spec import STATE_WIDTH as MAGNETIC_STATE_WIDTH

EE_RGBA = (0.15, 0.55, 0.25, 1.0)
TABLE_RGBA = (0.62, 0.52, 0.40, 1.0)
MAGNET_RGBA = (1.0, 0.75, 0.0, 1.0)
EE_DIAMETER = 0.02  # the raw-MuJoCo backend's end-effector sphere


@dataclass(frozen=True)
class Body:
    """One drawn body: ``shape`` ``"sphere"`` or ``"cube"``, centre and size in metres."""

    name: str
    shape: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneView:
    """The bodies of one state; ``magnet`` is ``(ball centre, box centre)`` when the magnetic
    force acts, else None; ``force`` its magnitude in N."""

    bodies: tuple[Body, ...]
    magnet: tuple[tuple[float, float, float], tuple[float, float, float]] | None
    force: float

    def body(self, name: str) -> Body:
        """The body called ``name`` (``KeyError`` if there is none)."""
        for b in self.bodies:
            if b.name == name:
                return b
        raise KeyError(name)


#: Bodies whose poses ``/scene/poses`` carries, in that order.
POSE_BODIES = ("ball", "box", "end_effector")


def _xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    return (float(x), float(y), float(z))


def scene_view(state: np.ndarray) -> SceneView:
    """The view of a flat Magnetic state (float [11]; colours by argmax, as the env's
    ground truth reads them). ``ValueError`` on a wrong size or a non-finite value."""
    s = np.asarray(state, dtype=np.float64).ravel()
    if s.shape != (MAGNETIC_STATE_WIDTH,):
        raise ValueError(f"Magnetic state: {s.size} floats, expected {MAGNETIC_STATE_WIDTH}")
    if not np.all(np.isfinite(s)):
        raise ValueError("Magnetic state: contains NaN or inf")
    ball_colour = int(np.argmax(s[BALL_COLOR_COLS]))
    box_colour = int(np.argmax(s[BOX_COLOR_COLS]))
    ball_xy, box_xy, ee = s[BALL_POS_COLS], s[BOX_POS_COLS], s[EE_POS_COLS]
    r, h = scene.BALL_RADIUS, scene.BOX_HALF_SIZE
    ball = Body("ball", "sphere", _xyz(*ball_xy, scene.TABLE_TOP_Z + r), _xyz(2 * r, 2 * r, 2 * r),
                scene.COLOUR_RGBA[ball_colour])  # fmt: skip
    box = Body("box", "cube", _xyz(*box_xy, scene.TABLE_TOP_Z + h), _xyz(2 * h, 2 * h, 2 * h),
               scene.COLOUR_RGBA[box_colour])  # fmt: skip
    d = EE_DIAMETER
    effector = Body("end_effector", "sphere", _xyz(*ee), _xyz(d, d, d), EE_RGBA)
    tx, ty, tz = scene.TABLE_FULL_SIZE
    table = Body("table", "cube", _xyz(0.0, 0.0, scene.TABLE_TOP_Z - tz / 2), _xyz(tx, ty, tz),
                 TABLE_RGBA)  # fmt: skip
    force = scene.magnetic_force(ball_xy, box_xy, ball_colour, box_colour)
    magnitude = float(np.hypot(force[0], force[1]))
    magnet = (ball.position, box.position) if magnitude > 0.0 else None
    return SceneView((ball, box, effector, table), magnet, magnitude)
