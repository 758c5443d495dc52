"""Pure message conversions: images, angles, detections, stamps, on real rosbags message objects."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from flightrl.errors import SourceError
from flightrl.ingest import messages
from flightrl.ingest.records import Box
from flightrl.ingest.sources.rostypes import make_typestore
from tests import bagfactory

STORE = make_typestore(ros1=False)
LEGACY = make_typestore(ros1=True)


def test_raw_image_honours_row_padding_and_channel_order():
    rgb = np.random.default_rng(1).integers(0, 256, (5, 7, 3), dtype=np.uint8)
    bgr_padded = np.zeros((5, 7 * 3 + 11), np.uint8)  # step > width × 3, as some drivers write
    bgr_padded[:, : 7 * 3] = rgb[..., ::-1].reshape(5, -1)
    msg = STORE.types["sensor_msgs/msg/Image"](
        header=bagfactory._header(STORE, 1.0), height=5, width=7, encoding="bgr8", is_bigendian=0,
        step=bgr_padded.shape[1], data=bgr_padded.reshape(-1))
    np.testing.assert_array_equal(messages.image_to_rgb(msg), rgb)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8", "rgba8", "bgra8"])
def test_every_supported_encoding_decodes_to_the_rgb_written(encoding):
    rgb = np.random.default_rng(2).integers(0, 256, (4, 6, 3), dtype=np.uint8)
    msg, expected = bagfactory._raw_image(STORE, 1.0, rgb, encoding)
    out = messages.image_to_rgb(msg)
    assert out.shape == (4, 6, 3) and out.dtype == np.uint8
    np.testing.assert_array_equal(out, expected)


def test_unsupported_encoding_names_it_and_the_supported_ones():
    msg, _ = bagfactory._raw_image(STORE, 1.0, np.zeros((2, 2, 3), np.uint8), "16UC1")
    with pytest.raises(SourceError) as err:
        messages.image_to_rgb(msg, where="cam.bag topic /depth")
    assert "16UC1" in err.value.message
    assert all(enc in err.value.fix for enc in messages.RAW_ENCODINGS)
    assert err.value.where == "cam.bag topic /depth"


def test_decode_compressed_png_and_jpeg_and_garbage():
    rgb = np.random.default_rng(3).integers(0, 256, (8, 8, 3), dtype=np.uint8)
    ok, png = cv2.imencode(".png", rgb[..., ::-1])
    np.testing.assert_array_equal(messages.decode_compressed(png.tobytes()), rgb)
    flat = np.full((16, 16, 3), (200, 40, 90), np.uint8)
    ok, jpg = cv2.imencode(".jpg", flat[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert np.abs(messages.decode_compressed(jpg.tobytes()).astype(int) - flat).max() <= 3
    with pytest.raises(SourceError, match="could not be decoded"):
        messages.decode_compressed(b"not an image at all")


def test_compressed_format_from_format_string_or_magic():
    cls = STORE.types["sensor_msgs/msg/CompressedImage"]
    header = bagfactory._header(STORE, 0.0)
    assert messages.compressed_format(cls(header=header, format="png", data=np.zeros(4, np.uint8))) == "png"
    png_magic = np.frombuffer(b"\x89PNG\r\n\x1a\n", np.uint8)
    assert messages.compressed_format(cls(header=header, format="", data=png_magic)) == "png"
    assert messages.compressed_format(cls(header=header, format="rgb8; jpeg compressed bgr8",
                                          data=png_magic)) == "jpeg"


def test_stamp_falls_back_to_log_time_when_header_is_zero():
    msg = STORE.types["geometry_msgs/msg/Vector3Stamped"](
        header=bagfactory._header(STORE, 0.0), vector=STORE.types["geometry_msgs/msg/Vector3"](x=0, y=0, z=0))
    assert messages.stamp_seconds(msg, 5_250_000_000) == pytest.approx(5.25)
    msg.header.stamp = bagfactory._stamp(STORE, 12.5)
    assert messages.stamp_seconds(msg, 5_250_000_000) == pytest.approx(12.5)


def _joint_state(names, degrees):
    return STORE.types["sensor_msgs/msg/JointState"](
        header=bagfactory._header(STORE, 1.0), name=names, position=np.radians(degrees),
        velocity=np.zeros(0), effort=np.zeros(0))


def test_joint_state_finds_axes_by_name_in_any_order():
    yaw, pitch, roll = messages.angles_from_joint_state(_joint_state(["gimbal_tilt_joint", "gimbal_pan_joint"],
                                                                     [-30.0, 15.0]))
    assert (yaw, pitch, roll) == (pytest.approx(15.0), pytest.approx(-30.0), 0.0)


def test_joint_state_without_pitch_lists_the_joints():
    with pytest.raises(SourceError) as err:
        messages.angles_from_joint_state(_joint_state(["yaw", "zoom"], [1.0, 2.0]))
    assert "yaw, zoom" in err.value.message


def test_vector3_units_rule():
    assert messages.vector3_units(np.array([[0.1, -1.2, 3.0]])) == "rad"
    assert messages.vector3_units(np.array([[0.1, -45.0, 3.0]])) == "deg"
    assert messages.vector3_units(np.array([[0.1, -1.2, 3.0]]), "deg") == "deg"


def test_quaternion_signs_follow_rep103_to_flightrl():
    half = math.sqrt(0.5)
    # REP-103: +90° about z turns left (counter-clockwise): flightrl yaw is −90.
    yaw, pitch, _ = messages.quaternion_to_yaw_pitch_roll(0.0, 0.0, half, half)
    assert yaw == pytest.approx(-90.0) and pitch == pytest.approx(0.0, abs=1e-9)
    # +30° about y (left axis) tips the nose down: flightrl pitch is −30.
    s, c = math.sin(math.radians(15)), math.cos(math.radians(15))
    yaw, pitch, _ = messages.quaternion_to_yaw_pitch_roll(0.0, s, 0.0, c)
    assert pitch == pytest.approx(-30.0) and yaw == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("angles", [(12.0, -45.0, 3.0), (-170.0, -89.0, -5.0), (95.0, 30.0, 0.0)])
def test_quaternion_round_trip(angles):
    msg = bagfactory._gimbal_msg(STORE, 1.0, angles, "quaternion", "rad")
    q = msg.quaternion
    got = messages.quaternion_to_yaw_pitch_roll(q.x, q.y, q.z, q.w)
    np.testing.assert_allclose(got, angles, atol=1e-6)


def test_detections_both_vision_msgs_layouts_give_the_same_boxes():
    boxes = [Box(cx=100.5, cy=40.25, w=20.0, h=10.0, confidence=0.75, class_id="3"),
             Box(cx=5.0, cy=6.0, w=1.0, h=2.0, confidence=0.5, class_id="1")]
    new = messages.detections_record(2.0, bagfactory._detections_msg(STORE, 2.0, boxes, legacy=False), (640, 480))
    old = messages.detections_record(2.0, bagfactory._detections_msg(LEGACY, 2.0, boxes, legacy=True))
    assert new.boxes == tuple(boxes) and old.boxes == tuple(boxes)
    assert new.image_size == (640, 480) and old.image_size is None


def test_detection_takes_its_best_hypothesis():
    msg = bagfactory._detections_msg(STORE, 1.0, [Box(1, 2, 3, 4, 0.2, "low")], legacy=False)
    hypothesis = STORE.types["vision_msgs/msg/ObjectHypothesis"](class_id="high", score=0.9)
    msg.detections[0].results.append(STORE.types["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=hypothesis, pose=msg.detections[0].results[0].pose))
    (box,) = messages.detections_record(1.0, msg).boxes
    assert (box.class_id, box.confidence) == ("high", 0.9)


def test_twist_command_converts_rep103_rad_per_second():
    msg = bagfactory._command_msg(STORE, 1.0, (20.0, -10.0), "twist")
    (cmd,) = messages.command_records("geometry_msgs/msg/TwistStamped", [(1.0, msg)])
    assert (cmd.yaw_rate_dps, cmd.pitch_rate_dps) == (pytest.approx(20.0), pytest.approx(-10.0))
