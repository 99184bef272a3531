"""Message types by name and messages <-> plain data (what topic echo/pub rely on)."""

import pytest
from sensor_msgs.msg import Image
from visirl_msgs.msg import Keypoints, TrainingProgress

from visirl_ros.msgtypes import (MessageTypeError, get_field, get_message_class, message_to_dict,
                                   normalize_type, set_message_fields, to_plain, type_name_of)


def test_normalize_and_import():
    assert normalize_type("std_msgs/String") == "std_msgs/msg/String"
    assert normalize_type("visirl_msgs/msg/Keypoints") == "visirl_msgs/msg/Keypoints"
    assert get_message_class("visirl_msgs/Keypoints") is Keypoints
    assert type_name_of(Keypoints()) == "visirl_msgs/msg/Keypoints"


@pytest.mark.parametrize("name", ["nope_msgs/msg/Foo", "std_msgs/msg/Nope", "not a type", "std_msgs/msg/lower"])
def test_unknown_types_raise_one_clear_error(name):
    with pytest.raises(MessageTypeError) as err:
        get_message_class(name)
    assert name.split("/")[0] in str(err.value) or "malformed" in str(err.value)


def test_message_to_dict_nested_and_truncated():
    msg = Image(height=2, width=3, encoding="rgb8", step=9, data=bytes(range(18)))
    d = message_to_dict(msg, truncate_length=4)
    assert list(d) == ["header", "height", "width", "encoding", "is_bigendian", "step", "data"]
    assert d["header"]["stamp"] == {"sec": 0, "nanosec": 0}
    assert d["data"] == [0, 1, 2, 3, "..."]
    assert message_to_dict(msg, no_arr=True)["data"].endswith("length: 18>")


def test_set_fields_round_trip_with_nested_sequences():
    values = {"stage": "irl:weighted", "iteration": 3, "total": 10, "loss": 0.5,
              "metrics": [{"name": "a", "value": 1.0}, {"name": "b", "value": 2.5}],
              "header": {"frame_id": "f", "stamp": {"sec": 4, "nanosec": 5}}}
    msg = set_message_fields(TrainingProgress(), values)
    assert msg.metrics[1].name == "b" and msg.metrics[1].value == 2.5
    back = message_to_dict(msg)
    assert back["metrics"] == values["metrics"] and back["header"] == values["header"]


def test_set_fields_special_stamps_and_errors():
    msg = set_message_fields(Keypoints(), {"header": "auto", "x": [1.0, 2.0]}, clock_now=12.5)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 500_000_000)
    assert list(msg.x) == [1.0, 2.0]
    with pytest.raises(MessageTypeError, match="no field 'nope'"):
        set_message_fields(Keypoints(), {"nope": 1})
    with pytest.raises(MessageTypeError, match="bad value"):
        set_message_fields(Keypoints(), {"width": "wide"})


def test_get_field_and_plain_scalars():
    msg = set_message_fields(Keypoints(), {"header": {"stamp": {"sec": 7}}, "width": 64})
    assert get_field(msg, "header.stamp.sec") == 7
    assert to_plain(get_field(msg, "width")) == 64
    with pytest.raises(MessageTypeError, match="header.nope"):
        get_field(msg, "header.nope")
