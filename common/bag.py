"""MCAP bags of the bus (``apfnav record`` / ``replay``): the layout, a writer, a reader with clear errors.

The layout of one bag (one file, the README's "Bags" section):

- **exact** channels, one per Zenoh key, topic = the key (``robot/odom``): the payload bytes as they
  crossed the bus, ``message_encoding`` ``msgpack``, the apfnav type's JSON Schema as schema (MessagePack
  decodes to the same structure). Replay reads only these, so a replay is byte for byte the recording.
- **json** side channels, topic ``json/<key>``: the same message as JSON with the same ``jsonschema``
  schema, generated from the msgspec Struct: what Foxglove shows without a plugin.
- **ros2** side channels, ``/odom`` (nav_msgs/msg/Odometry), ``/tf``, ``/scan`` (sensor_msgs/msg/LaserScan),
  ``/cmd_vel`` (geometry_msgs/msg/TwistStamped): CDR by the ROS 2 bridge's mapping, ``ros2msg`` schemas
  from rosbags' Jazzy typestore, channel metadata ``offered_qos_profiles`` and ``topic_type_hash`` as
  rosbag2 writes them; a fleet robot's under its name (``/r1/odom``). A bag of only these
  (``--channels ros2``) has the ``ros2`` profile and is a rosbag2 bag (``ros2 bag info``, rosbags'
  reader); a mixed bag has the generic profile.

Every message's ``log_time`` is its arrival at the recorder (wall clock, ns since the epoch) and its
``publish_time`` the sim stamp it carries (ns of sim time; the arrival for messages without a stamp).
Bag-level facts are the ``apfnav`` metadata record (namespace, version) and, when known, the scenario
file as the attachment ``scenario.toml``.
"""

from __future__ import annotations

import dataclasses
import heapq
import struct
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import msgspec

try:
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer
except ImportError as exc:  # the bag extra is not installed
    missing = (exc.name or "mcap").split(".")[0]
    raise ImportError(f"bags need the bag extra ({missing} is missing): pip install 'apfnav[bag]'") from None

from .codec import Codec, InvalidMessageError, codec_for_key, robot_topic
from .messages import LaserScan, Odometry, Twist
from .transport import key_matches

CHANNEL_FAMILIES = ("exact", "json", "ros2")
SCENARIO_ATTACHMENT = "scenario.toml"
#: A chunk is closed and the file flushed at least this often, so ``kill -9`` loses at most this much.
FLUSH_INTERVAL_S = 1.0
_JSON = msgspec.json.Encoder()


class BagError(Exception):
    """A file that is not a readable bag (not MCAP, truncated, or without apfnav channels)."""


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One sample of an exact channel."""

    key: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int


#: A bag's samples are handed out in order through a buffer of at most this many: the recorder writes
#: them as they arrive, so none lies this far from its place (one that does is a BagError).
REORDER_LIMIT = 10_000

T = TypeVar("T")


def in_order(items: Iterable[T], key: Callable[[T], Any], limit: int = REORDER_LIMIT) -> Iterator[T]:
    """``items`` as a stable sort by ``key`` puts them, holding ``limit`` of them at most: BagError when
    one comes after an item of a greater key was handed out (it lay more than ``limit`` from its place)."""
    heap: list[tuple[Any, int, T]] = []
    last = None
    for seq, item in enumerate(items):
        k = key(item)
        if last is not None and k < last:
            raise BagError(f"a sample lies more than {limit} samples from its place in the bag's order")
        heapq.heappush(heap, (k, seq, item))
        if len(heap) > limit:
            last, _, out = heapq.heappop(heap)
            yield out
    while heap:
        yield heapq.heappop(heap)[2]


@dataclasses.dataclass
class Bag:
    """What :func:`read_bag` found: the bag's facts, and its exact samples read again as they are wanted
    (:meth:`messages`), so that a bag of any length is never held in memory whole."""

    path: Path
    namespace: str | None
    scenario_toml: bytes | None
    channel_counts: dict[str, int]  # topic -> messages, every channel (exact, json, ros2)
    truncated: bool  # the file ended before its footer (the recorder was killed); messages up to the last chunk
    families: tuple[str, ...] = CHANNEL_FAMILIES
    exact_counts: dict[str, int] = dataclasses.field(default_factory=dict)  # key -> samples on its exact channel

    def keys(self) -> list[str]:
        return sorted(self.exact_counts)

    @property
    def count(self) -> int:
        """The exact samples: what :meth:`messages` hands out."""
        return sum(self.exact_counts.values())

    def messages(self) -> Iterator[BagMessage]:
        """The exact samples in log-time order (one arrival time keeps the file's order), read from the file
        a chunk at a time (:func:`in_order` holds :data:`REORDER_LIMIT` at most)."""
        return in_order(self._in_file_order(), key=lambda m: m.log_time_ns)

    def _in_file_order(self) -> Iterator[BagMessage]:
        left = self.count  # a truncated file: what the first reading found, and no more
        for channel, record in _with_channels(_Records(self.path)):
            if left == 0:
                return
            if channel is not None and channel.metadata.get("apfnav") == "exact":
                left -= 1
                yield BagMessage(channel.topic, record.data, record.log_time, record.publish_time)


def ns_of_sim_time(stamp_s: float) -> int:
    return max(0, round(stamp_s * 1e9))


class RosChannels:
    """The ROS 2 side channels of apfnav keys (needs the ros2 extra)."""

    #: rosbag2's offered_qos_profiles (Jazzy, v9): rclcpp::QoS(10) and SensorDataQoS.
    QOS_YAML = {
        "reliable": "- history: keep_last\n  depth: 10\n  reliability: reliable\n  durability: volatile\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n"
        "    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n"
        "    nsec: 854775807\n  avoid_ros_namespace_conventions: false",
        "sensor": "- history: keep_last\n  depth: 5\n  reliability: best_effort\n  durability: volatile\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n"
        "    nsec: 854775807\n  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 9223372036\n"
        "    nsec: 854775807\n  avoid_ros_namespace_conventions: false",
    }

    def __init__(self) -> None:
        from apfnav.services.ros2_bridge import mapping, wire  # ImportError names the ros2 extra

        self.wire = wire
        m = mapping
        # topic of the key after the namespace -> [(ROS topic, ROS type, QoS, apfnav message -> ROS message)]
        self.by_topic: dict[str, list[tuple[str, str, str, Callable[[object], object]]]] = {
            "odom": [
                ("/odom", m.ODOMETRY, "reliable", m.odometry_to_ros),
                ("/tf", m.TF_MESSAGE, "reliable", m.tf_to_ros),
            ],
            "scan": [("/scan", m.LASER_SCAN, "sensor", m.scan_to_ros)],
            "cmd_vel": [("/cmd_vel", m.TWIST_STAMPED, "reliable", lambda c: m.twist_to_ros(c, True))],
        }
        self._warm_up()

    def _warm_up(self) -> None:
        """Convert, serialise and describe one message of every channel now, not on the run's first
        samples: the first of each builds rosbags' types and serialiser (~0.1 s of one core, holding
        the GIL), and a recorder that stalls while the run starts is a subscriber the router drops
        odometry for."""
        samples = {
            "odom": Odometry(0.0, 0.0, 0.0, 0.0),
            "scan": LaserScan(0.0, 0.0, 0.0, 1.0, 0.1, 1.0, [1.0]),
            "cmd_vel": Twist(0.0, 0.0, 0.0),
        }
        for topic, channels in self.by_topic.items():
            for _ros_topic, ros_type, qos, convert in channels:
                self.wire.serialize(convert(samples[topic]), ros_type)
                self.schema(ros_type)
                self.metadata(ros_type, qos)

    def schema(self, ros_type: str) -> bytes:
        text, _ = self.wire.typestore().generate_msgdef(ros_type, ros_version=2)
        return text.encode()

    def metadata(self, ros_type: str, qos: str) -> dict[str, str]:
        return {"offered_qos_profiles": self.QOS_YAML[qos], "topic_type_hash": self.wire.type_hash(ros_type)}


def json_schema(message_type: type) -> dict:
    """The JSON Schema of a message's JSON form: msgspec's, where a scan's "no return" (+inf, which JSON
    cannot write; msgspec writes null) is allowed as null."""
    schema = msgspec.json.schema(message_type)
    scan = schema.get("$defs", {}).get("LaserScan")
    if scan is not None:
        scan["properties"]["ranges_m"]["items"] = {
            "anyOf": [{"type": "number"}, {"type": "null"}],
            "description": "metres; null: no return within range_max_m (+inf in msgpack and ROS)",
        }
    return schema


def check_families(families: Iterable[str]) -> tuple[str, ...]:
    """``families`` as a tuple; ValueError unless it is a non-empty subset of :data:`CHANNEL_FAMILIES`."""
    chosen = tuple(families)
    unknown = set(chosen) - set(CHANNEL_FAMILIES)
    if unknown or not chosen:
        choices = ", ".join(CHANNEL_FAMILIES)
        raise ValueError(f"channel families {sorted(unknown) or '(none)'}: choose from {choices}")
    return chosen


class BagWriter:
    """Writes samples of one namespace into an MCAP file; thread-safe; channels registered on first use.

    :meth:`write` never raises for a bad payload (it is recorded as it came, on its exact channel, and
    counted); an ``OSError`` of the file (a full disk) is raised so the caller can stop recording.
    """

    def __init__(
        self,
        path: Path | str,
        namespace: str,
        families: Iterable[str] = CHANNEL_FAMILIES,
        scenario_toml: bytes | None = None,
        chunk_size: int = 256 * 1024,
    ) -> None:
        self.families = check_families(families)
        self.namespace = namespace
        self.ros = RosChannels() if "ros2" in self.families else None
        self._file = open(path, "wb")  # closed by close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2" if self.families == ("ros2",) else "", library="apfnav")
        self._writer.add_metadata("apfnav", {"namespace": namespace, "channels": ",".join(self.families)})
        if scenario_toml is not None:
            now = time.time_ns()
            self._writer.add_attachment(now, now, SCENARIO_ATTACHMENT, "application/toml", scenario_toml)
        self._lock = threading.Lock()
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self.written = 0  # samples
        self.undecodable = 0  # samples recorded only exactly: not a valid message of their key's type
        self.closed = False

    def _schema_id(self, name: str, encoding: str, data: Callable[[], bytes]) -> int:
        if name not in self._schemas:
            self._schemas[name] = self._writer.register_schema(name, encoding, data())
        return self._schemas[name]

    def _channel(self, topic: str, encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        if topic not in self._channels:
            self._channels[topic] = self._writer.register_channel(topic, encoding, schema_id, metadata)
        return self._channels[topic]

    def _json_schema_id(self, codec: Codec) -> int:
        name = f"apfnav.{codec.message_type.__name__}"
        return self._schema_id(name, "jsonschema", lambda: _JSON.encode(json_schema(codec.message_type)))

    def write(self, key: str, payload: bytes, log_time_ns: int) -> None:
        """Record one sample that arrived at ``log_time_ns``."""
        codec = codec_for_key(self.namespace, key)
        message = None
        if codec is not None:
            try:
                message = codec.decode(payload)
            except InvalidMessageError:
                self.undecodable += 1
        stamp = getattr(message, "stamp", None)
        publish_ns = ns_of_sim_time(stamp) if isinstance(stamp, float) else log_time_ns
        with self._lock:
            if self.closed:
                return
            if "exact" in self.families:
                schema = self._json_schema_id(codec) if codec is not None else 0
                channel = self._channel(key, "msgpack", schema, {"apfnav": "exact"})
                self._writer.add_message(channel, log_time_ns, payload, publish_ns)
            if message is not None and "json" in self.families:
                channel = self._channel(f"json/{key}", "json", self._json_schema_id(codec), {"apfnav": "json"})
                self._writer.add_message(channel, log_time_ns, _JSON.encode(message), publish_ns)
            if message is not None and self.ros is not None:
                self._write_ros(key, message, log_time_ns, publish_ns)
            self.written += 1
            if time.monotonic() - self._last_flush >= FLUSH_INTERVAL_S:
                self._flush()

    def _write_ros(self, key: str, message: object, log_time_ns: int, publish_ns: int) -> None:
        assert self.ros is not None
        robot, topic = robot_topic(self.namespace, key) or ("", "")
        for ros_topic, ros_type, qos, convert in self.ros.by_topic.get(topic, []):
            topic = f"/{robot}{ros_topic}" if robot else ros_topic  # a fleet robot's under its name: /r1/odom
            schema = self._schema_id(ros_type, "ros2msg", lambda t=ros_type: self.ros.schema(t))
            channel = self._channel(topic, "cdr", schema, self.ros.metadata(ros_type, qos))
            data = self.ros.wire.serialize(convert(message), ros_type)
            self._writer.add_message(channel, log_time_ns, data, publish_ns)

    def _flush(self) -> None:
        self._writer.flush()
        self._last_flush = time.monotonic()

    def flush(self) -> None:
        """Close the open chunk and push the file to the OS (what survives a ``kill -9``)."""
        with self._lock:
            if not self.closed:
                self._flush()

    def close(self) -> None:
        """Write the summary and footer and close the file (idempotent)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def abandon(self) -> None:
        """Close the file without a footer (after a write error: the data so far stays recoverable)."""
        with self._lock:
            self.closed = True
            try:
                self._file.close()
            except OSError:
                pass  # the disk that failed the write may fail the close too; nothing more to save


class _Records:
    """The records of a file in its order, one at a time, up to its end or its first damage; after a
    reading, ``truncated`` says whether the file ended before its footer."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.truncated = False

    def __iter__(self) -> Iterator[object]:
        try:
            stream = open(self.path, "rb")  # closed below
        except OSError as exc:
            raise BagError(f"{self.path}: cannot read ({exc.strerror})") from None
        with stream:
            iterator = iter(StreamReader(stream, record_size_limit=1 << 30).records)
            try:
                first = next(iterator)
            except (McapError, struct.error, ValueError, EOFError) as exc:
                raise BagError(f"{self.path}: not an MCAP file ({type(exc).__name__}: {exc})") from None
            yield first
            footer = False
            while True:
                try:
                    record = next(iterator)
                except StopIteration:
                    break
                except Exception:  # a cut-off record shows up as any of a dozen decode errors
                    self.truncated = True
                    return
                footer = footer or isinstance(record, Footer)
                yield record
            self.truncated = not footer


def _with_channels(records: Iterable[object]) -> Iterator[tuple[Channel | None, Any]]:
    """(its channel, the message) for each message on a channel declared before it; (None, the record) for
    every other record but a channel."""
    channels: dict[int, Channel] = {}
    for record in records:
        if isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id in channels:
                yield channels[record.channel_id], record
        else:
            yield None, record


def read_bag(path: Path | str, *, allow_truncated: bool = False) -> Bag:
    """A bag's facts, from one reading that keeps no sample; :class:`BagError` for a file that is not one
    (or is truncated, unless allowed). Its samples are read again by :meth:`Bag.messages`."""
    path = Path(path)
    records = _Records(path)
    counts: dict[str, int] = {}
    exact: dict[str, int] = {}
    namespace = scenario = None
    families = CHANNEL_FAMILIES
    for channel, record in _with_channels(records):
        if channel is not None:
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.metadata.get("apfnav") == "exact":
                exact[channel.topic] = exact.get(channel.topic, 0) + 1
        elif isinstance(record, Metadata) and record.name == "apfnav":
            namespace = record.metadata.get("namespace")
            families = tuple(f for f in record.metadata.get("channels", "").split(",") if f in CHANNEL_FAMILIES)
        elif isinstance(record, Attachment) and record.name == SCENARIO_ATTACHMENT:
            scenario = record.data
    bag = Bag(path, namespace, scenario, counts, records.truncated, families, exact)
    if records.truncated and not allow_truncated:
        raise BagError(
            f"{path}: the file ends before its footer (was the recorder killed?); {bag.count} messages "
            f"are readable up to the last complete chunk: apfnav recover {path} FIXED.mcap"
        )
    return bag


def chosen(key: str, keys: list[str], exclude: list[str]) -> bool:
    """Whether ``key`` matches one of ``keys`` (any when empty) and none of ``exclude``."""
    return (not keys or any(key_matches(k, key) for k in keys)) and not any(key_matches(x, key) for x in exclude)


def select(messages: Iterable[BagMessage], keys: list[str], exclude: list[str]) -> Iterator[BagMessage]:
    """The messages whose key is :func:`chosen`, as they come."""
    return (m for m in messages if chosen(m.key, keys, exclude))


def remap(key: str, old_namespace: str | None, new_namespace: str | None) -> str:
    """``key`` moved from the recorded namespace to ``new_namespace`` (unchanged when either is unknown)."""
    if old_namespace is None or new_namespace is None or not key.startswith(old_namespace + "/"):
        return key
    return new_namespace + key[len(old_namespace) :]


def recover(source: Path | str, target: Path | str) -> int:
    """Rewrite what is readable of a truncated bag into a finished one; the number of samples kept."""
    bag = read_bag(source, allow_truncated=True)
    if "exact" not in bag.families:
        raise BagError(f"{source}: a bag of only {', '.join(bag.families)} channels cannot be rebuilt")
    writer = BagWriter(target, bag.namespace or "robot", bag.families, bag.scenario_toml)
    kept = 0
    for message in bag.messages():
        writer.write(message.key, message.payload, message.log_time_ns)
        kept += 1
    writer.close()
    return kept
