"""ROS message types that rosbags' bundled stores lack: vision_msgs, in both layouts seen in the wild, and
mavros_msgs/Altitude (the hover height's message where a bag has no ``rel_alt`` Float64).

Bags carry their own message definitions (ROS1 connection headers, ROS2 ``metadata.yaml``/MCAP
schemas), and readers build their types from those. These definitions serve the typestores we
use where a recording carries none, and the test factory that writes recordings.

- ``VISION_MSGS_4``: vision_msgs 4.x (ROS2 Humble and later): ``bbox.center.position.x``,
  ``results[].hypothesis.class_id`` / ``.score``.
- ``VISION_MSGS_LEGACY``: vision_msgs 1.x (ROS1 Noetic): ``bbox.center.x`` (a
  ``geometry_msgs/Pose2D``), ``results[].id`` (int64) / ``.score``.
"""

from __future__ import annotations

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

VISION_MSGS_4: dict[str, str] = {
    "vision_msgs/msg/Point2D": "float64 x\nfloat64 y\n",
    "vision_msgs/msg/Pose2D": "vision_msgs/Point2D position\nfloat64 theta\n",
    "vision_msgs/msg/BoundingBox2D": "vision_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesis": "string class_id\nfloat64 score\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "vision_msgs/ObjectHypothesis hypothesis\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nstring id\n"
    ),
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}

VISION_MSGS_LEGACY: dict[str, str] = {
    "vision_msgs/msg/BoundingBox2D": "geometry_msgs/Pose2D center\nfloat64 size_x\nfloat64 size_y\n",
    "vision_msgs/msg/ObjectHypothesisWithPose": (
        "int64 id\nfloat64 score\ngeometry_msgs/PoseWithCovariance pose\n"
    ),
    "vision_msgs/msg/Detection2D": (
        "std_msgs/Header header\nvision_msgs/ObjectHypothesisWithPose[] results\n"
        "vision_msgs/BoundingBox2D bbox\nsensor_msgs/Image source_img\n"
    ),
    "vision_msgs/msg/Detection2DArray": "std_msgs/Header header\nvision_msgs/Detection2D[] detections\n",
}


MAVROS_MSGS: dict[str, str] = {
    "mavros_msgs/msg/Altitude": (
        "std_msgs/Header header\nfloat32 monotonic\nfloat32 amsl\nfloat32 local\nfloat32 relative\n"
        "float32 terrain\nfloat32 bottom_clearance\n"
    ),
}
"""mavros_msgs/Altitude as MAVROS (ROS1 and ROS2) defines it: ``relative`` is metres above home."""


def make_typestore(ros1: bool = False, *, legacy_vision: bool | None = None) -> Typestore:
    """ROS1 Noetic or ROS2 Humble types plus vision_msgs (legacy layout by default for ROS1) and mavros_msgs/Altitude."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    legacy = ros1 if legacy_vision is None else legacy_vision
    types = {}
    for name, text in {**(VISION_MSGS_LEGACY if legacy else VISION_MSGS_4), **MAVROS_MSGS}.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
