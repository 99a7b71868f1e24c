"""The wire contract: round trips, validation on decode, and decoders that only raise our error."""

import math

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from apfnav.common.codec import Codec, InvalidMessageError, encode
from apfnav.common.messages import (
    DesiredPose,
    Goal,
    ObstacleMap,
    Odometry,
    Status,
    TrackedMover,
    Tracks,
    Twist,
    Workspace,
)

WS = Workspace(0.0, 5.5, 0.0, 5.0)
SAMPLES = [
    Odometry(stamp=1.25, x=1.0, y=2.0, theta=0.5, v=0.2, omega=-0.1),
    DesiredPose(stamp=1.25, x=1.1, y=2.0, theta=0.4, f_x=3.0, f_y=-1.0, goal_distance_m=2.0, stalled=True),
    Twist(stamp=1.25, v=0.26, omega=1.0, d=0.01, alpha=0.1, psi=-0.2, lyapunov_v=0.5, state="goal_reached"),
    Goal(x=4.0, y=4.5, theta=1.57, tolerance_m=0.05),
    Goal(x=4.0, y=4.5),
    ObstacleMap(workspace=WS, xs=[2.5, 1.0], ys=[2.75, 1.0], radii=[0.5, 0.1]),
    Status(service="apf", state="running", received=10, rejected=2, published=8, last_error="x"),
    Tracks(stamp=1.2, tracks=[TrackedMover(id=3, x=1.0, y=2.0, vx=0.3, vy=-0.1, radius=0.25, covariance=[0.01] * 16)]),
]


@pytest.mark.parametrize("message", SAMPLES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips_unchanged(message):
    assert Codec(type(message)).decode(encode(message)) == message


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e7])
def test_odometry_with_nan_inf_or_absurd_position_is_rejected(bad):
    payload = msgspec.msgpack.encode({"type": "Odometry", "stamp": 0.0, "x": bad, "y": 0.0, "theta": 0.0})
    with pytest.raises(InvalidMessageError, match=r"\$\.x"):
        Codec(Odometry).decode(payload)


def test_negative_stamp_is_rejected():
    payload = msgspec.msgpack.encode({"type": "Twist", "stamp": -0.02, "v": 0.0, "omega": 0.0})
    with pytest.raises(InvalidMessageError, match="stamp"):
        Codec(Twist).decode(payload)


def test_a_twist_put_on_the_odometry_key_is_rejected_as_the_wrong_type():
    with pytest.raises(InvalidMessageError, match=r"\$\.type"):
        Codec(Odometry).decode(encode(Twist(stamp=0.0, v=0.1, omega=0.0)))


def test_untagged_map_of_the_right_shape_is_rejected():
    payload = msgspec.msgpack.encode({"stamp": 0.0, "x": 0.0, "y": 0.0, "theta": 0.0})
    with pytest.raises(InvalidMessageError, match="type"):
        Codec(Odometry).decode(payload)


def test_oversized_payload_is_rejected_before_decoding():
    codec = Codec(Odometry, max_payload_bytes=1024)
    with pytest.raises(InvalidMessageError, match="exceeds"):
        codec.decode(b"\x00" * 2048)


def test_obstacle_map_with_arrays_of_different_length_is_rejected():
    payload = msgspec.msgpack.encode(
        {"type": "ObstacleMap", "workspace": msgspec.to_builtins(WS), "xs": [1.0], "ys": [], "radii": [0.2]}
    )
    with pytest.raises(InvalidMessageError, match="length"):
        Codec(ObstacleMap).decode(payload)


def test_inverted_workspace_is_rejected():
    payload = msgspec.msgpack.encode(
        {"type": "ObstacleMap", "workspace": {"x_min": 1.0, "x_max": 0.0, "y_min": 0.0, "y_max": 1.0}}
    )
    with pytest.raises(InvalidMessageError, match="x_min < x_max"):
        Codec(ObstacleMap).decode(payload)


def test_a_newer_sender_with_extra_fields_is_still_understood():
    data = msgspec.to_builtins(SAMPLES[0]) | {"covariance": [0.1, 0.2], "frame": "odom"}
    assert Codec(Odometry).decode(msgspec.msgpack.encode(data)) == SAMPLES[0]


def test_an_older_sender_without_the_optional_fields_gets_defaults():
    payload = msgspec.msgpack.encode({"type": "Twist", "stamp": 0.5, "v": 0.1, "omega": 0.2})
    twist = Codec(Twist).decode(payload)
    assert (twist.state, twist.lyapunov_v) == ("tracking", 0.0)


def test_a_map_with_walls_decodes_in_a_reader_that_predates_walls_and_an_old_map_gets_no_walls():
    class OldObstacleMap(msgspec.Struct, tag="ObstacleMap"):  # the message before walls were added
        workspace: Workspace
        xs: list[float] = []
        ys: list[float] = []
        radii: list[float] = []

    new = ObstacleMap(
        workspace=WS, xs=[1.0], ys=[2.0], radii=[0.3], wall_x1=[0.0], wall_y1=[1.0], wall_x2=[2.0], wall_y2=[1.0]
    )
    old = msgspec.msgpack.decode(encode(new), type=OldObstacleMap)
    assert (old.xs, old.radii) == ([1.0], [0.3])
    from_old = Codec(ObstacleMap).decode(msgspec.msgpack.encode(old))
    assert from_old.wall_x1 == [] and from_old.xs == [1.0]


CODECS = [Codec(t) for t in (Odometry, DesiredPose, Twist, Goal, ObstacleMap, Status, Tracks)]


@pytest.mark.parametrize(
    "bad",
    [{"x": math.nan}, {"vx": math.inf}, {"covariance": [0.0] * 15}, {"radius": -0.1}],
    ids=["nan position", "inf speed", "short covariance", "negative radius"],
)
def test_a_track_with_nan_inf_a_short_covariance_or_a_negative_radius_is_rejected(bad):
    fields = {"id": 1, "x": 1.0, "y": 2.0, "vx": 0.3, "vy": 0.0, "radius": 0.25, "covariance": [0.0] * 16, **bad}
    payload = msgspec.msgpack.encode({"type": "Tracks", "stamp": 1.0, "tracks": [fields]})
    with pytest.raises(InvalidMessageError):
        Codec(Tracks).decode(payload)


@settings(max_examples=300, deadline=None)
@given(payload=st.binary(max_size=512))
def test_arbitrary_bytes_never_raise_anything_but_our_decode_error(payload):
    for codec in CODECS:
        try:
            codec.decode(payload)
        except InvalidMessageError:
            pass


msgpack_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(value=msgpack_values, tag=st.sampled_from(["Odometry", "Twist", "DesiredPose", "Goal", "ObstacleMap", "X"]))
def test_valid_msgpack_of_any_shape_never_raises_anything_but_our_decode_error(value, tag):
    candidates = [value, {"type": tag, "stamp": value, "x": value, "workspace": value, "xs": value}]
    for candidate in candidates:
        payload = msgspec.msgpack.encode(candidate)
        for codec in CODECS:
            try:
                codec.decode(payload)
            except InvalidMessageError:
                pass
