"""What a viewer draws of the Magnetic scene (``fcdl_sim.magnetic.scene_view``, pure numpy)
and its ``/scene/markers`` / ``/scene/poses`` messages; none of it imports robosuite or
MuJoCo."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from fcdl_sim.magnetic import scene
from fcdl_sim.magnetic.scene_view import POSE_BODIES, scene_view


def _state(ball_colour: int, box_colour: int, ball=(0.1, -0.05), box=(-0.1, 0.15),
           ee=(0.0, 0.02, 1.1)) -> np.ndarray:  # fmt: skip
    s = np.zeros(11)
    s[ball_colour] = 1.0
    s[2:4] = ball
    s[4 + box_colour] = 1.0
    s[6:8] = box
    s[8:11] = ee
    return s


def test_bodies_sit_where_the_state_says_in_their_colours() -> None:
    view = scene_view(_state(scene.RED, scene.BLACK))
    ball, box, ee = (view.body(n) for n in POSE_BODIES)
    assert ball.position == pytest.approx((0.1, -0.05, scene.TABLE_TOP_Z + scene.BALL_RADIUS))
    assert box.position == pytest.approx((-0.1, 0.15, scene.TABLE_TOP_Z + scene.BOX_HALF_SIZE))
    assert ee.position == pytest.approx((0.0, 0.02, 1.1))
    assert ball.rgba == scene.COLOUR_RGBA[scene.RED] and box.rgba == scene.COLOUR_RGBA[scene.BLACK]
    assert ball.shape == "sphere" and box.shape == "cube"
    assert ball.size == pytest.approx((2 * scene.BALL_RADIUS,) * 3)
    assert view.body("table").position[2] + view.body("table").size[2] / 2 == pytest.approx(
        scene.TABLE_TOP_Z
    )


@pytest.mark.parametrize(("ball", "box"), [(0, 0), (0, 1), (1, 0), (1, 1)])
def test_magnet_line_exactly_when_the_force_acts(ball: int, box: int) -> None:
    s = _state(ball, box)
    view = scene_view(s)
    force = scene.magnetic_force(s[2:4], s[6:8], ball, box)
    assert view.force == pytest.approx(float(np.hypot(*force)))
    if ball == box == scene.RED:
        assert view.force > 0
        assert view.magnet == (view.body("ball").position, view.body("box").position)
    else:
        assert view.magnet is None and view.force == 0.0


def test_noisy_colours_are_read_by_argmax_and_bad_states_refused() -> None:
    s = _state(scene.RED, scene.RED)
    s[0:2] = (0.6, 0.4)
    assert scene_view(s).magnet is not None
    with pytest.raises(ValueError, match="11"):
        scene_view(np.zeros(10))
    s[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        scene_view(s)


def test_marker_and_pose_messages() -> None:
    pytest.importorskip("visualization_msgs.msg", reason="source scripts/env.sh")
    from fcdl_sim.ros.scene_msgs import MAGNET_ID, markers_msg, poses_msg
    from std_msgs.msg import Header
    from visualization_msgs.msg import Marker

    header = Header(frame_id="sim")
    for colours, acting in (((0, 0), True), ((0, 1), False)):
        view = scene_view(_state(*colours))
        markers = markers_msg(view, header).markers
        assert [m.id for m in markers] == [0, 1, 2, 3, MAGNET_ID]
        assert [m.type for m in markers[:4]] == [Marker.SPHERE, Marker.CUBE, Marker.SPHERE,
                                                 Marker.CUBE]  # fmt: skip
        assert all(m.header.frame_id == "sim" and m.ns == "magnetic" for m in markers)
        arrow = markers[MAGNET_ID]
        assert arrow.type == Marker.ARROW
        assert arrow.action == (Marker.ADD if acting else Marker.DELETE)
        if acting:
            start, end = arrow.points
            assert (start.x, start.y, end.x, end.y) == pytest.approx((0.1, -0.05, -0.1, 0.15))
            assert arrow.color.a == 1.0
        ball = markers[0]
        assert (ball.color.r, ball.color.g, ball.color.b) == pytest.approx(
            scene.COLOUR_RGBA[colours[0]][:3]
        )
        poses = poses_msg(view, header).poses
        assert len(poses) == len(POSE_BODIES) == 3
        for pose, name in zip(poses, POSE_BODIES):
            p = (pose.position.x, pose.position.y, pose.position.z)
            assert p == pytest.approx(view.body(name).position)
            assert pose.orientation.w == 1.0


def test_scene_view_never_imports_the_physics() -> None:
    code = (
        "import sys\n"
        "import fcdl_sim.magnetic.scene_view\n"
        "bad = [m for m in ('mujoco', 'robosuite') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "ros_ws" / "src" / "fcdl_sim"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"},
                         timeout=120)  # fmt: skip
    assert out.returncode == 0, out.stderr
