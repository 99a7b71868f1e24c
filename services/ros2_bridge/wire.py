"""ROS 2 (Jazzy) over Zenoh as rmw_zenoh_cpp writes it: keys, tokens, GIDs, the attachment, CDR.

Everything here is docs/ros2-wire.md turned into pure functions, checked
byte for byte against its examples (tests/test_ros2_wire.py):

- data key ``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``;
- liveliness tokens ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<ns>/<node>[/<topic>/<type>/<hash>/<qos>]``
  with every ``/`` inside a name written ``%``;
- GID = XXH3-128 of the entity's token, low 64 bits first, little-endian;
- the 33-byte attachment: sequence (int64 LE, from 1), source time (int64 LE, ns), 0x10, GID;
- CDR (XCDR1, little-endian, 4-byte encapsulation header) by ``rosbags``' Jazzy typestore:
  no hand-written CDR for the standard types.

``rosbags`` and ``xxhash`` are the ``ros2`` extra: importing this module without them raises
:class:`MissingExtraError` with the one line that installs them.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import cache
from typing import Any, Literal

try:
    import xxhash
    from rosbags.typesys import Stores, get_typestore
except ImportError as exc:  # the ros2 extra is not installed
    raise ImportError(
        f"the ROS 2 bridge needs the ros2 extra ({exc.name} is missing): pip install 'apfnav[ros2]'"
    ) from None

EndpointKind = Literal["MP", "MS", "SS", "SC"]
#: rmw_zenoh's QoS strings (fields left empty where they are its defaults).
QOS_RELIABLE_10 = "::,10:,:,:,,"  # rclcpp::QoS(10)
QOS_SENSOR_DATA = "2::,5:,:,:,,"  # best effort, depth 5: what lidar drivers use
ATTACHMENT_BYTES = 33
_GID_BYTES = 16
_ATTACHMENT = struct.Struct("<qqB16s")


class WireError(ValueError):
    """A sample that is not what rmw_zenoh would have put: bad attachment, undecodable CDR."""


@cache
def typestore() -> Any:
    return get_typestore(Stores.ROS2_JAZZY)


@cache
def type_hash(ros_type: str) -> str:
    """The RIHS01 hash of a ROS 2 type, e.g. ``geometry_msgs/msg/TwistStamped``."""
    return typestore().hash_rihs01(ros_type)


def dds_type_name(ros_type: str) -> str:
    """``nav_msgs/msg/Odometry`` → ``nav_msgs::msg::dds_::Odometry_`` (rmw_zenoh's mangled type)."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def topic_path(namespace: str, topic: str) -> str:
    """The fully qualified topic without leading or trailing ``/``: (``/robot1``, ``cmd_vel``) → ``robot1/cmd_vel``."""
    if topic.startswith("/"):
        return topic.strip("/")
    return "/".join(part for part in (namespace.strip("/"), topic.strip("/")) if part)


def data_key(domain: int, topic: str, ros_type: str) -> str:
    """The key rmw_zenoh publishes and subscribes a topic on (``topic`` fully qualified, no leading ``/``)."""
    return f"{domain}/{topic}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


def mangle(name: str) -> str:
    """A name inside a token: every ``/`` becomes ``%`` (the root ``/`` is ``%``)."""
    return name.replace("/", "%")


def node_token(domain: int, zid: str, node_id: int, node: str, namespace: str = "/", enclave: str = "/") -> str:
    """The NN token of a node (``nid == eid``)."""
    return f"@ros2_lv/{domain}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{node}"


def endpoint_token(
    kind: EndpointKind,
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    node: str,
    topic: str,
    ros_type: str,
    qos: str = QOS_RELIABLE_10,
    namespace: str = "/",
    enclave: str = "/",
) -> str:
    """The token of a publisher (MP), subscription (MS) or service endpoint; ``topic`` fully qualified."""
    head = f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(namespace)}/{node}"
    return f"{head}/{mangle('/' + topic.lstrip('/'))}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}"


def gid(token: str) -> bytes:
    """The entity's GID: XXH3-128 of its token, low 64 bits then high 64, little-endian."""
    return xxhash.xxh3_128(token.encode()).intdigest().to_bytes(_GID_BYTES, "little")


@dataclass(frozen=True)
class Attachment:
    """What rmw_zenoh attaches to every sample (Jazzy ≥ 0.2.4)."""

    sequence: int
    source_time_ns: int
    gid: bytes

    def encode(self) -> bytes:
        return _ATTACHMENT.pack(self.sequence, self.source_time_ns, _GID_BYTES, self.gid)

    @classmethod
    def decode(cls, data: bytes | None) -> Attachment:
        """Parse an attachment; :class:`WireError` for anything rmw_zenoh would drop or throw on."""
        if data is None:
            raise WireError("no attachment (rmw_zenoh drops such samples)")
        if len(data) != ATTACHMENT_BYTES:
            raise WireError(f"attachment of {len(data)} bytes, not {ATTACHMENT_BYTES}")
        sequence, source_time_ns, gid_length, gid_bytes = _ATTACHMENT.unpack(data)
        if gid_length != _GID_BYTES:
            raise WireError(f"GID length {gid_length}, not {_GID_BYTES}")
        if sequence < 0:  # publishers count from 1 (rmw_zenoh) or from 0 (zenoh-ros2-sdk); never below
            raise WireError(f"sequence number {sequence} is negative")
        return cls(sequence, source_time_ns, gid_bytes)


class PublisherWire:
    """One ROS 2 publisher's wire state: its token, GID and sequence number (from 1)."""

    def __init__(self, token: str) -> None:
        self.token = token
        self.gid = gid(token)
        self._sequence = 0

    def attachment(self, source_time_ns: int) -> bytes:
        self._sequence += 1
        return Attachment(self._sequence, source_time_ns, self.gid).encode()


def serialize(message: object, ros_type: str) -> bytes:
    """CDR (little-endian, with the encapsulation header) of a rosbags message object."""
    return bytes(typestore().serialize_cdr(message, ros_type))


def deserialize(payload: bytes, ros_type: str) -> Any:
    """A rosbags message from CDR; :class:`WireError` for bytes that are not that type."""
    if len(payload) < 4 or payload[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise WireError(f"{ros_type}: no XCDR1 encapsulation header")
    try:
        return typestore().deserialize_cdr(payload, ros_type)
    except Exception as exc:  # rosbags raises assorted errors (struct, index, unicode) on bad bytes
        raise WireError(f"{ros_type}: undecodable CDR ({type(exc).__name__}: {exc})") from None
