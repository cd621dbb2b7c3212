"""Reading ROS 1 bags (format 2.0) with rosbags into a time-ordered stream of typed events, without ROS.

    with open_bag("run.bag", scan_topic="scan") as bag:
        print(bag.topics, bag.duration)
        for ev in bag.messages():          # a generator: the bag is never loaded whole
            if isinstance(ev, ScanEvent): ...

Events come in bag-time order: ScanEvent (sensor_msgs/LaserScan on `scan_topic`) or, when `scan_topic` holds a depth
camera's data, CameraEvent (a sensor_msgs/Image paired by stamp with its CameraInfo, or a sensor_msgs/PointCloud2, as
recorded: ROS's message classes deserialize them), OdomEvent (from `odom_topic` nav_msgs/Odometry, or,
when odom_topic is None, from every odom_frame -> base_frame transform on /tf), TfEvent (one per transform on /tf and
/tf_static), GroundTruthEvent (optional topic: nav_msgs/Odometry, geometry_msgs/PoseStamped,
PoseWithCovarianceStamped or TransformStamped). Stamps are integer nanoseconds (`*_ns`); `.stamp` gives seconds.
Topic names match with or without the leading slash.

Message types are decoded with rosbags' ROS 1 Noetic store (plus tf2_msgs/TFMessage) when the bag's md5 matches it,
else from the definition stored in the bag: old bags whose definitions name `roslib/Header` still read.
Every failure is a BagError subclass whose message names the file (and the topic): BagNotFoundError,
BagVersionError (not format 2.0), BagTruncatedError (cut short or never indexed), BagEmptyError (valid, but no
messages), BagIndexError (an index neither rosbags nor, where ROS is installed, ROS's rosbag can read: the latter
is tried when rosbags refuses one), BagTopicError (a topic that is not there; lists those that are), BagReadError (a
record that fails). A message that does not decode is a BadRecordEvent in the stream, not an error.
"""

import collections
import dataclasses
import os
import struct
from typing import Tuple

import numpy as np

from ekf_rgbd_slam.yaw_quaternion import yaw_from_quaternion

TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"
_REWRITE_HINT = (
    "rewrite it with ROS's `rosbag filter IN.bag OUT.bag True` (or `rosbag reindex IN.bag` for a bag "
    "that was never closed)"
)


class BagError(Exception):
    """A bag that cannot be read as asked; the message names the file and, where it applies, the topic."""


class BagNotFoundError(BagError):
    pass


class BagVersionError(BagError):
    pass


class BagTruncatedError(BagError):
    pass


class BagIndexError(BagError):
    pass


class BagEmptyError(BagError):
    pass


class BagTopicError(BagError):
    pass


class BagReadError(BagError):
    pass


class _IndexBlock:
    """The entries of one connection in one chunk's index as int64 rows (time, chunk position, offset)."""

    def __init__(self, seq, entries):
        self.seq = seq  # the order it was read in
        self.entry_type = type(entries[0])
        self.rows = np.array(entries, dtype=np.int64).reshape(-1, 3)

    def __lt__(self, other):  # (rosbags sorts each connection's list; the order is set by _CompactIndex)
        return self.seq < other.seq


class _CompactIndex:
    """One connection's message index as int64 columns: 24 bytes an entry instead of rosbags' tuple of three Python
    ints (~170 bytes; the campus route's 634 000 entries held ~107 MB, and freed Python objects do not give the
    memory back). Entries in rosbags' order (its stable sort by time of the entries as read); iterated as rosbags'
    own entry type, a block at a time, so its messages() reads them unchanged."""

    _BLOCK = 4096

    def __init__(self, blocks):
        blocks = sorted(blocks, key=lambda b: b.seq)
        self._type = blocks[0].entry_type if blocks else tuple
        rows = np.concatenate([b.rows for b in blocks]) if blocks else np.zeros((0, 3), np.int64)
        self._rows = rows[np.argsort(rows[:, 0], kind="stable")]

    def __len__(self):
        return len(self._rows)

    def __iter__(self):
        make = self._type
        for start in range(0, len(self._rows), self._BLOCK):
            for row in self._rows[start : start + self._BLOCK].tolist():
                yield make(*row)


_compact_reader = None


def _compact_index_reader():
    """rosbags' Reader with each chunk's index data kept as int64 rows (_CompactIndex) as it is read."""
    global _compact_reader
    if _compact_reader is None:
        from rosbags.rosbag1 import Reader

        class CompactIndexReader(Reader):
            def read_index_data(self, pos, indexes):
                part = collections.defaultdict(list)
                super().read_index_data(pos, part)
                for conn, entries in part.items():
                    if entries:
                        indexes[conn].append(_IndexBlock(self._blocks_read, entries))
                        self._blocks_read += 1

            def open(self):
                self._blocks_read = 0
                super().open()
                self.indexes = {conn: _CompactIndex(blocks) for conn, blocks in self.indexes.items()}
                self.connections = [c._replace(msgcount=len(self.indexes[c.id])) for c in self.connections]

        _compact_reader = CompactIndexReader
    return _compact_reader


def ros1_typestore():
    """ROS 1 Noetic type store plus tf2_msgs/TFMessage (which the stock store lacks)."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg(TF_MESSAGE_MSG, "tf2_msgs/msg/TFMessage"))
    return store


class _Stamped:
    """Events stamped in integer nanoseconds (`stamp_ns`); `.stamp` in seconds."""

    @property
    def stamp(self):
        return self.stamp_ns * 1e-9


@dataclasses.dataclass(frozen=True, eq=False)
class ScanEvent(_Stamped):
    stamp_ns: int  # [ns] header.stamp
    bag_time_ns: int  # [ns]
    topic: str
    frame_id: str
    angle_min: float  # [rad]
    angle_increment: float  # [rad]
    range_min: float  # [m]
    range_max: float  # [m]
    ranges: np.ndarray  # [m] float32, +inf = no return (REP 117)
    intensities: np.ndarray  # float32, empty if none

    def bearings(self):
        """Beam bearings [rad] in the scan frame."""
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges), dtype=np.float64)


@dataclasses.dataclass(frozen=True, eq=False)
class CameraEvent(_Stamped):
    """A depth camera's input, serialized as recorded (ROS 1 wire format, what a subscriber receives): kind "depth",
    a sensor_msgs/Image and the sensor_msgs/CameraInfo of the same stamp; kind "points", a sensor_msgs/PointCloud2."""

    stamp_ns: int  # [ns] header.stamp
    bag_time_ns: int  # [ns] of the later of image and camera_info
    topic: str
    frame_id: str
    kind: str  # "depth" or "points"
    raw: bytes  # the Image or PointCloud2
    info_raw: bytes = b""  # the CameraInfo (kind "depth")


# The scan topic's message type -> the kind of input (the node's input/source).
SCAN_KINDS = {"sensor_msgs/LaserScan": "scan", "sensor_msgs/Image": "depth", "sensor_msgs/PointCloud2": "points"}
PAIR_QUEUE = 5  # images / camera_infos held back waiting for their partner (the node's TimeSynchronizer queue)


@dataclasses.dataclass(frozen=True)
class OdomEvent(_Stamped):
    stamp_ns: int  # [ns]
    bag_time_ns: int  # [ns]
    frame_id: str  # odom frame
    child_frame_id: str  # base frame
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]
    source: str  # "topic" or "tf"


@dataclasses.dataclass(frozen=True)
class TfEvent(_Stamped):
    stamp_ns: int  # [ns]
    bag_time_ns: int  # [ns]
    parent: str
    child: str
    translation: Tuple[float, float, float]  # [m]
    rotation: Tuple[float, float, float, float]  # quaternion x y z w
    static: bool  # from /tf_static

    @property
    def yaw(self):
        return yaw_from_quaternion(*self.rotation)


@dataclasses.dataclass(frozen=True)
class GroundTruthEvent(_Stamped):
    stamp_ns: int  # [ns]
    bag_time_ns: int  # [ns]
    frame_id: str
    x: float  # [m]
    y: float  # [m]
    theta: float  # [rad]


@dataclasses.dataclass(frozen=True)
class BadRecordEvent:
    """A message that does not decode as its type (a damaged record); the rest of the bag goes on."""

    bag_time_ns: int  # [ns]
    topic: str
    error: str


@dataclasses.dataclass(frozen=True)
class TopicInfo:
    msgtype: str  # ROS 1 name, e.g. sensor_msgs/LaserScan
    count: int


def _ros1_name(msgtype):
    return msgtype.replace("/msg/", "/")


def _check_header(path):
    """Version and index checks rosbags reports only vaguely (or by a bare assert)."""
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        magic = f.readline(64)
        if magic.startswith(b"#ROSRECORD V"):
            raise BagVersionError(
                "%s: a ROS bag of the old format %s (#ROSRECORD, ROS before 1.1); only format 2.0 "
                "is read: convert it with ROS's `rosbag fix %s NEW.bag`"
                % (path, magic[len(b"#ROSRECORD V") :].strip().decode("ascii", "replace"), path)
            )
        if not magic.startswith(b"#ROSBAG V"):
            raise BagVersionError("%s: not a ROS bag (first line %r)" % (path, magic[:20]))
        version = magic[len(b"#ROSBAG V") :].strip().decode("ascii", "replace")
        if version != "2.0":
            raise BagVersionError(
                "%s: bag format version %s is not supported (only 2.0); %s"
                % (
                    path,
                    version,
                    "convert it with ROS's `rosbag fix %s NEW.bag`" % path
                    if version.startswith("1.")
                    else _REWRITE_HINT,
                )
            )
        raw = f.read(4)
        if len(raw) < 4:
            raise BagTruncatedError("%s: truncated inside the bag header (%d bytes)" % (path, size))
        (header_len,) = struct.unpack("<I", raw)
        header = f.read(header_len)
        if len(header) < header_len:
            raise BagTruncatedError("%s: truncated inside the bag header (%d bytes)" % (path, size))
    fields, i = {}, 0
    while i + 4 <= len(header):
        (n,) = struct.unpack_from("<I", header, i)
        name, _, value = header[i + 4 : i + 4 + n].partition(b"=")
        fields[name] = value
        i += 4 + n
    index_pos = struct.unpack("<Q", fields[b"index_pos"])[0] if len(fields.get(b"index_pos", b"")) == 8 else None
    if index_pos is None:
        raise BagIndexError("%s: bag header has no index_pos; %s" % (path, _REWRITE_HINT))
    if index_pos == 0:
        raise BagTruncatedError(
            "%s: bag was never indexed (recording cut short?); run `rosbag reindex %s`" % (path, path)
        )
    counts = [
        struct.unpack("<I", fields[k])[0] for k in (b"conn_count", b"chunk_count") if len(fields.get(k, b"")) == 4
    ]
    if index_pos == size and counts == [0, 0]:
        raise BagEmptyError("%s: a valid bag with no messages (no connections, no chunks)" % path)
    if index_pos >= size:
        raise BagTruncatedError(
            "%s: truncated: %d bytes, but its index starts at byte %d; the end of the recording "
            "is missing (a copy cut short?)" % (path, size, index_pos)
        )


class Bag:
    """An open ROS 1 bag; use open_bag(). Context manager; `.messages()` is a generator of events."""

    def __init__(
        self,
        path,
        scan_topic="scan",
        odom_topic=None,
        tf_topic="/tf",
        tf_static_topic="/tf_static",
        ground_truth_topic=None,
        odom_frame="odom",
        base_frame="base_link",
        camera_info_topic=None,
    ):
        from rosbags.rosbag1 import ReaderError

        self.path = str(path)
        if not os.path.isfile(self.path):
            raise BagNotFoundError("%s: no such bag file" % self.path)
        _check_header(self.path)
        self._reader = _compact_index_reader()(self.path)
        self.reader_name = "rosbags"
        try:
            self._reader.open()
        except (ReaderError, AssertionError, struct.error, ValueError, KeyError, IndexError) as e:
            # ValueError covers UnicodeDecodeError: a damaged connection header (found by the fuzz suite).
            what = str(e) or "index size mismatch"
            if "Could not read" in what:  # rosbags' words for a short read: the file ends early
                raise BagTruncatedError(
                    "%s: truncated: the file ends inside its index (%d bytes; %s); the end of "
                    "the recording is missing" % (self.path, os.path.getsize(self.path), what)
                ) from None
            # Old bags whose index rosbags refuses but ROS's own reader takes (e.g. the 2010 scan_tools demo bag).
            self._reader = _RosbagApiReader.open(self.path)
            if self._reader is None:
                raise BagIndexError(
                    "%s: rosbags cannot read the bag's index (%s) and ROS's rosbag Python API is not "
                    "installed; %s" % (self.path, what, _REWRITE_HINT)
                ) from None
            self.reader_name = "rosbag (ROS's Python API: rosbags refused the index: %s)" % what
        try:
            self._init_topics(scan_topic, odom_topic, tf_topic, tf_static_topic, ground_truth_topic, camera_info_topic)
        except BagError:
            self._reader.close()
            raise
        self._store = ros1_typestore()
        self.odom_frame, self.base_frame = odom_frame, base_frame

    def _init_topics(self, scan_topic, odom_topic, tf_topic, tf_static_topic, ground_truth_topic, camera_info_topic):
        self.topics = {t: TopicInfo(_ros1_name(i.msgtype), i.msgcount) for t, i in sorted(self._reader.topics.items())}
        self.scan_topic = self._topic(scan_topic, tuple(SCAN_KINDS))
        self.scan_kind = SCAN_KINDS[self.topics[self.scan_topic].msgtype]  # "scan", "depth" or "points"
        self.camera_info_topic = None
        if self.scan_kind == "depth":
            # image_transport's convention: the camera_info next to the image (camera/depth/image_raw -> .../camera_info)
            self.camera_info_topic = self._topic(
                camera_info_topic or self.scan_topic.rsplit("/", 1)[0] + "/camera_info", ("sensor_msgs/CameraInfo",)
            )
        self.odom_topic = self._topic(odom_topic, ("nav_msgs/Odometry",)) if odom_topic else None
        self.tf_topics = [t for t in (self._find(tf_topic), self._find(tf_static_topic)) if t is not None]
        for t in self.tf_topics:
            self._topic(t, ("tf2_msgs/TFMessage", "tf/tfMessage"))
        self.ground_truth_topic = (
            self._topic(
                ground_truth_topic,
                (
                    "nav_msgs/Odometry",
                    "geometry_msgs/PoseStamped",
                    "geometry_msgs/PoseWithCovarianceStamped",
                    "geometry_msgs/TransformStamped",
                ),
            )
            if ground_truth_topic
            else None
        )
        self._static_topic = self._find(tf_static_topic)

    def _find(self, topic):
        if topic is None:
            return None
        for name in (topic, "/" + topic.lstrip("/"), topic.lstrip("/")):
            if name in self.topics:
                return name
        return None

    def _topic(self, topic, msgtypes):
        name = self._find(topic)
        if name is None:
            listing = ", ".join("%s (%s, %d msgs)" % (t, i.msgtype, i.count) for t, i in self.topics.items())
            raise BagTopicError("%s: no topic %r; the bag has: %s" % (self.path, topic, listing or "no topics"))
        if self.topics[name].msgtype not in msgtypes:
            raise BagTopicError(
                "%s: topic %s is %s, expected %s" % (self.path, name, self.topics[name].msgtype, " or ".join(msgtypes))
            )
        return name

    def _register(self, conn):
        """Make conn's type decodable: the stock definition if the md5 matches, else the bag's own text."""
        from rosbags.typesys import get_types_from_msg

        if conn.msgtype in self._store.fielddefs:
            if self._store.generate_msgdef(conn.msgtype)[1] == conn.digest:
                return
            raise BagReadError(
                "%s: topic %s: type %s has md5 %s, not the ROS Noetic %s"
                % (self.path, conn.topic, conn.msgtype, conn.digest, self._store.generate_msgdef(conn.msgtype)[1])
            )
        try:
            self._store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        except Exception as e:
            raise BagReadError(
                "%s: topic %s: cannot decode type %s (%s)" % (self.path, conn.topic, conn.msgtype, e)
            ) from None

    @property
    def start_time(self):
        """[s] bag time of the first message."""
        return self._reader.start_time * 1e-9

    @property
    def end_time(self):
        return self._reader.end_time * 1e-9

    @property
    def duration(self):
        """[s]"""
        return self._reader.duration * 1e-9

    @property
    def scan_count(self):
        return self.topics[self.scan_topic].count

    def messages(self, start=None, end=None):
        """Events with bag time in [start, end) (absolute [s]; None = open), in bag-time order."""
        from rosbags.rosbag1 import ReaderError

        wanted = {self.scan_topic, self.camera_info_topic, self.odom_topic, self.ground_truth_topic} | set(
            self.tf_topics
        )
        self._images, self._infos = (
            collections.OrderedDict(),
            collections.OrderedDict(),
        )  # stamp -> waiting for its pair
        conns = [c for c in self._reader.connections if c.topic in wanted]
        for c in conns:
            self._register(c)
        start_ns = None if start is None else int(round(start * 1e9))
        end_ns = None if end is None else int(round(end * 1e9))
        it = self._reader.messages(connections=conns, start=start_ns, stop=end_ns)
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except Exception as e:  # noqa: B902 (rosbags raises many kinds on a damaged file)
                raise BagReadError(
                    "%s: a record cannot be read (%s: %s); %s" % (self.path, type(e).__name__, e, _REWRITE_HINT)
                ) from None
            try:
                events = list(self._events(conn.topic, t_ns, self._store.deserialize_ros1(raw, conn.msgtype), raw))
            except Exception as e:  # noqa: B902 (a damaged message: SerdeError, struct.error, IndexError, ...)
                yield BadRecordEvent(t_ns, conn.topic, "%s: %s" % (type(e).__name__, e))
                continue
            for ev in events:
                yield ev

    def _events(self, topic, t_ns, msg, raw):
        if topic == self.scan_topic and self.scan_kind == "points":
            yield CameraEvent(_ns(msg.header.stamp), t_ns, topic, msg.header.frame_id, "points", bytes(raw))
        elif topic == self.scan_topic and self.scan_kind == "depth" or topic == self.camera_info_topic:
            for ev in self._pair(topic, t_ns, msg, bytes(raw)):
                yield ev
        elif topic == self.scan_topic:
            yield ScanEvent(
                _ns(msg.header.stamp),
                t_ns,
                topic,
                msg.header.frame_id,
                float(msg.angle_min),
                float(msg.angle_increment),
                float(msg.range_min),
                float(msg.range_max),
                np.asarray(msg.ranges, dtype=np.float32),
                np.asarray(msg.intensities, dtype=np.float32),
            )
        elif topic in self.tf_topics:
            for tr in msg.transforms:
                t, q = tr.transform.translation, tr.transform.rotation
                ev = TfEvent(
                    _ns(tr.header.stamp),
                    t_ns,
                    tr.header.frame_id.lstrip("/"),
                    tr.child_frame_id.lstrip("/"),
                    (t.x, t.y, t.z),
                    (q.x, q.y, q.z, q.w),
                    topic == self._static_topic,
                )
                yield ev
                if self.odom_topic is None and (ev.parent, ev.child) == (self.odom_frame, self.base_frame):
                    yield OdomEvent(ev.stamp_ns, t_ns, ev.parent, ev.child, t.x, t.y, ev.yaw, "tf")
        else:
            # Odometry and ground truth share the pose layouts; both topics may be the same one.
            pose, frame = _pose_of(msg)
            if topic == self.odom_topic:
                yield OdomEvent(
                    _ns(msg.header.stamp),
                    t_ns,
                    frame,
                    getattr(msg, "child_frame_id", ""),
                    pose[0],
                    pose[1],
                    pose[2],
                    "topic",
                )
            if topic == self.ground_truth_topic:
                yield GroundTruthEvent(_ns(msg.header.stamp), t_ns, frame, pose[0], pose[1], pose[2])

    def _pair(self, topic, t_ns, msg, raw):
        """An image and its camera_info by exact stamp, as message_filters' TimeSynchronizer pairs them: each side
        holds PAIR_QUEUE unmatched messages (the oldest is dropped), and a match drops everything older."""
        stamp = _ns(msg.header.stamp)
        mine, other = (self._images, self._infos) if topic == self.scan_topic else (self._infos, self._images)
        mine[stamp] = (t_ns, msg.header.frame_id, raw)
        while len(mine) > PAIR_QUEUE:
            mine.popitem(last=False)
        if stamp not in other:
            return
        (image_t, frame_id, image), (info_t, _, info) = self._images[stamp], self._infos[stamp]
        for waiting in (self._images, self._infos):
            for older in [s for s in waiting if s <= stamp]:
                del waiting[older]
        yield CameraEvent(stamp, max(image_t, info_t), self.scan_topic, frame_id, "depth", image, info)

    def close(self):
        self._reader.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _RosbagApiReader:
    """The part of rosbags' Reader that Bag uses, over ROS's rosbag Python API (raw messages, decoded by rosbags)."""

    @dataclasses.dataclass(frozen=True)
    class _Connection:
        topic: str
        msgtype: str  # rosbags' form: pkg/msg/Name
        digest: str
        msgdef: object  # .data: the definition text

    @dataclasses.dataclass(frozen=True)
    class _Topic:
        msgtype: str
        msgcount: int

    @dataclasses.dataclass(frozen=True)
    class _Text:
        data: str

    @classmethod
    def open(cls, path):
        """The reader, or None without ROS's rosbag module; BagIndexError when it cannot read the bag either."""
        try:
            import rosbag
        except ImportError:
            return None
        try:
            return cls(rosbag.Bag(path, skip_index=False))
        except Exception as e:  # noqa: B902 (rosbag raises ROSBagException, struct.error, ...)
            raise BagIndexError(
                "%s: neither rosbags nor ROS's rosbag can read the bag's index (%s: %s); %s"
                % (path, type(e).__name__, e, _REWRITE_HINT)
            ) from None

    def __init__(self, bag):
        self._bag = bag
        by_topic = {}
        for c in bag._connections.values():
            msgtype = c.datatype.replace("/", "/msg/", 1)
            by_topic.setdefault(c.topic, self._Connection(c.topic, msgtype, c.md5sum, self._Text(c.msg_def)))
        self.connections = list(by_topic.values())
        info = bag.get_type_and_topic_info().topics
        self.topics = {t: self._Topic(by_topic[t].msgtype, info[t].message_count) for t in by_topic}
        self.start_time = int(round(bag.get_start_time() * 1e9)) if self.topics else 0
        self.end_time = int(round(bag.get_end_time() * 1e9)) if self.topics else 0
        self.duration = self.end_time - self.start_time

    def messages(self, connections, start=None, stop=None):
        import rospy

        by_topic = {c.topic: c for c in connections}
        start_time = None if start is None else rospy.Time(nsecs=start)
        end_time = None if stop is None else rospy.Time(nsecs=stop - 1)  # rosbags' stop is exclusive
        for topic, raw, t in self._bag.read_messages(
            topics=list(by_topic), start_time=start_time, end_time=end_time, raw=True
        ):
            yield by_topic[topic], t.to_nsec(), raw[1]

    def close(self):
        self._bag.close()


def _ns(stamp):
    return int(stamp.sec) * 1000000000 + int(stamp.nanosec)


def _pose_of(msg):
    """(x, y, yaw) and frame of Odometry / PoseStamped / PoseWithCovarianceStamped / TransformStamped."""
    if hasattr(msg, "transform"):
        p, q = msg.transform.translation, msg.transform.rotation
    else:
        pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
        p, q = pose.position, pose.orientation
    return (p.x, p.y, yaw_from_quaternion(q.x, q.y, q.z, q.w)), msg.header.frame_id


def open_bag(
    path,
    scan_topic="scan",
    odom_topic=None,
    tf_topic="/tf",
    tf_static_topic="/tf_static",
    ground_truth_topic=None,
    odom_frame="odom",
    base_frame="base_link",
    camera_info_topic=None,
):
    """Open a ROS 1 bag for reading events; raises a BagError subclass naming the file (and topic) if it cannot.
    scan_topic: sensor_msgs/LaserScan, sensor_msgs/Image (with camera_info_topic, default: the image topic's sibling
    camera_info) or sensor_msgs/PointCloud2; `.scan_kind` says which ("scan", "depth", "points")."""
    return Bag(
        path,
        scan_topic,
        odom_topic,
        tf_topic,
        tf_static_topic,
        ground_truth_topic,
        odom_frame,
        base_frame,
        camera_info_topic,
    )


def time_references(path, topic):
    """{header.stamp [ns]: time_ref [ns]} of a sensor_msgs/TimeReference topic (e.g. /carmen/ipc_timestamp)."""
    from rosbags.rosbag1 import Reader

    path = str(path)
    if not os.path.isfile(path):
        raise BagNotFoundError("%s: no such bag file" % path)
    _check_header(path)
    store = ros1_typestore()
    try:
        with Reader(path) as r:
            conns = [c for c in r.connections if c.topic in (topic, "/" + topic.lstrip("/"))]
            if not conns:
                raise BagTopicError("%s: no topic %r; the bag has: %s" % (path, topic, ", ".join(sorted(r.topics))))
            out = {}
            for conn, _, raw in r.messages(connections=conns):
                msg = store.deserialize_ros1(raw, conn.msgtype)
                out[_ns(msg.header.stamp)] = _ns(msg.time_ref)
    except BagError:
        raise
    except Exception as e:  # noqa: B902 (rosbags raises many kinds on a damaged file)
        raise BagReadError(
            "%s: topic %s cannot be read (%s: %s); %s" % (path, topic, type(e).__name__, e, _REWRITE_HINT)
        ) from None
    return out
