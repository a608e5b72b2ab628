"""``/scene/markers`` (``visualization_msgs/MarkerArray``) and ``/scene/poses``
(``geometry_msgs/PoseArray``) of a Magnetic :class:`~fcdl_sim.magnetic.scene_view.SceneView`.

Markers (namespace ``magnetic``, ids fixed): 0 ball, 1 box, 2 end-effector, 3 table, 4 the
magnet arrow from the ball to the box while magnetism acts (``DELETE`` otherwise, so a
viewer removes it). Poses: ball, box, end-effector (``scene_view.POSE_BODIES``), identity
orientation.
"""

from __future__ import annotations

from geometry_msgs.msg import Point, Pose, PoseArray
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from fcdl_sim.magnetic.scene_view import MAGNET_RGBA, POSE_BODIES, Body, SceneView

NAMESPACE = "magnetic"
MAGNET_ID = 4
_SHAPES = {"sphere": Marker.SPHERE, "cube": Marker.CUBE}
_ARROW_SCALE = (0.006, 0.014, 0.02)  # shaft diameter, head diameter, head length


def _pose(position: tuple[float, float, float]) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
    pose.orientation.w = 1.0
    return pose


def _marker(header: Header, marker_id: int) -> Marker:
    m = Marker()
    m.header = header
    m.ns = NAMESPACE
    m.id = marker_id
    m.action = Marker.ADD
    m.pose.orientation.w = 1.0
    return m


def _colour(m: Marker, rgba: tuple[float, float, float, float]) -> None:
    m.color.r, m.color.g, m.color.b, m.color.a = (float(c) for c in rgba)


def _body_marker(header: Header, marker_id: int, body: Body) -> Marker:
    m = _marker(header, marker_id)
    m.type = _SHAPES[body.shape]
    m.pose = _pose(body.position)
    m.scale.x, m.scale.y, m.scale.z = (float(v) for v in body.size)
    _colour(m, body.rgba)
    return m


def markers_msg(view: SceneView, header: Header) -> MarkerArray:
    """The scene's markers with ``header`` (frame and stamp of the state they show)."""
    out = MarkerArray()
    names = ("ball", "box", "end_effector", "table")
    out.markers = [_body_marker(header, i, view.body(n)) for i, n in enumerate(names)]
    arrow = _marker(header, MAGNET_ID)
    arrow.type = Marker.ARROW
    if view.magnet is None:
        arrow.action = Marker.DELETE
    else:
        arrow.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in view.magnet]
        arrow.scale.x, arrow.scale.y, arrow.scale.z = _ARROW_SCALE
        _colour(arrow, MAGNET_RGBA)
    out.markers.append(arrow)
    return out


def poses_msg(view: SceneView, header: Header) -> PoseArray:
    """Poses of the ball, the box and the end-effector (in that order)."""
    msg = PoseArray()
    msg.header = header
    msg.poses = [_pose(view.body(n).position) for n in POSE_BODIES]
    return msg
