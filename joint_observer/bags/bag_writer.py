"""Write rosbag2 bags that ROS 2 Jazzy's ``ros2 bag info`` and ``ros2 bag play`` read.

The bag is a directory with metadata.yaml and one storage file (MCAP by default, or
sqlite3), written by rosbags with metadata version 9: the version Jazzy's rosbag2 (0.26)
writes itself, the first with QoS profiles stored as a YAML list with named policies.
Each topic carries the QoS profile its publisher offered, so ``ros2 bag play`` publishes
with the same reliability and durability: reliable/volatile by default,
best-effort for sensor-data topics.
"""

from __future__ import annotations

import operator
import shutil
import struct
import sys
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Literal

import rosbags.rosbag2.writer
import yaml
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError

from joint_observer import qos
from joint_observer.bags.source import one_line
from joint_observer.bags.types import TYPESTORE, msg_class, normalize_msgtype
from joint_observer.core.errors import BagError
from joint_observer.core.units import NS_PER_S

if TYPE_CHECKING:
    from collections.abc import Iterator
    from types import TracebackType

    from rosbags.interfaces import Connection

    if sys.version_info >= (3, 11):
        from typing import Self
    else:
        from typing_extensions import Self

METADATA_VERSION: Literal[9] = 9
#: RMW_DURATION_INFINITE (ns), as Jazzy records a default duration
INFINITE_NS = 2**63 - 1


def rosbag_qos(
    history: int,
    depth: int,
    reliability: int,
    durability: int,
    *,
    deadline_ns: int = INFINITE_NS,
    lifespan_ns: int = INFINITE_NS,
    liveliness: int = QosLiveliness.AUTOMATIC,
    lease_ns: int = INFINITE_NS,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A QoS profile as rosbag2 stores a publisher's offer (the policies as rmw numbers them)."""
    return Qos(
        QosHistory(history),
        depth,
        QosReliability(reliability),
        QosDurability(durability),
        QosTime(*divmod(deadline_ns, NS_PER_S)),
        QosTime(*divmod(lifespan_ns, NS_PER_S)),
        QosLiveliness(liveliness),
        QosTime(*divmod(lease_ns, NS_PER_S)),
        avoid_ros_namespace_conventions,
    )


def offered_qos(profile: qos.Profile) -> Qos:
    """A profile as rosbag2 stores a publisher's offer: the rest as Jazzy records defaults."""
    return rosbag_qos(
        QosHistory[profile.history.upper()],
        profile.depth,
        QosReliability[profile.reliability.upper()],
        QosDurability[profile.durability.upper()],
    )


#: the bag's QoS presets (:data:`joint_observer.qos.PRESETS`), as ``add_topic`` takes them
QOS_PRESETS = {name: offered_qos(profile) for name, profile in qos.PRESETS.items()}
RELIABLE_QOS = QOS_PRESETS['reliable']
"""rclpy's default publisher profile: keep last 10, reliable, volatile."""
SENSOR_DATA_QOS = QOS_PRESETS['sensor_data']
"""rclpy's ``qos_profile_sensor_data``: keep last 5, best effort, volatile."""
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
_MAX_TIME = 2**63


class BagWriter:
    """Write a new rosbag2 bag; use as a context manager.

    Example::

        with BagWriter('out_bag') as bag:
            bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState', qos='sensor_data')
            bag.write('/joint_states', stamp_ns, joint_state)
    """

    #: the rosbags writer class the bag is written with (a subclass may add storage)
    rosbags_writer: type[Writer] = Writer

    def __init__(self, path: str | Path, *, storage: str = 'mcap', force: bool = False) -> None:
        """Prepare to write a bag directory at ``path``.

        Args:
            path: the bag directory to create; it must not exist unless ``force``.
            storage: 'mcap' (default) or 'sqlite3'.
            force: remove an existing bag at ``path`` when opening.

        Raises:
            BagError: unknown storage, or ``path`` exists and ``force`` is False.

        """
        if storage not in STORAGES:
            msg = f"storage {storage!r} is not supported: expected 'mcap' or 'sqlite3'"
            raise BagError(msg)
        self.path = Path(path)
        self.storage = storage
        self.force = force
        self._refuse_existing()
        self._writer: Writer | None = None
        self._topics: dict[str, tuple[Connection, str]] = {}
        self.counts: dict[str, int] = {}

    def _refuse_existing(self) -> None:
        """Raise BagError if the path exists and overwriting was not asked for."""
        refuse_existing(self.path, force=self.force)

    def open(self) -> Self:
        """Create the bag directory (removing an old bag first if ``force``)."""
        if self._writer is not None:
            msg = f'{self.path}: the bag is open already; expected open() once'
            raise BagError(msg)
        self._refuse_existing()
        if self.path.exists():
            remove_bag(self.path)
        try:
            writer = self.rosbags_writer(
                self.path, version=METADATA_VERSION, storage_plugin=STORAGES[self.storage]
            )
            writer.open()
        except (WriterError, OSError) as err:
            msg = f'{self.path}: cannot create the bag: {one_line(err)}'
            raise BagError(msg) from err
        self._writer = writer
        return self

    def add_topic(self, topic: str, msgtype: str, *, qos: str | Qos = 'reliable') -> str:
        """Add a topic; returns its name made absolute ('joint_states' -> '/joint_states').

        Args:
            topic: topic name, as the publisher would resolve it in the root namespace.
            msgtype: message type, e.g. 'sensor_msgs/msg/JointState'.
            qos: the offered QoS: 'reliable' (default), 'sensor_data', or a rosbags ``Qos``.

        """
        writer = self._require_open()
        name = topic if topic.startswith('/') else f'/{topic}'
        if name == '/' or any(c.isspace() for c in name):
            msg = (
                f'{self.path}: topic name {topic!r} is invalid: '
                'expected a ROS name like /joint_states'
            )
            raise BagError(msg)
        if name in self._topics:
            msg = (
                f'{self.path}: topic {name!r} was added already as '
                f'{self._topics[name][1]}; expected each topic once'
            )
            raise BagError(msg)
        msgtype = normalize_msgtype(msgtype)
        msg_class(msgtype)
        profile = _qos_profile(qos)
        with _libyaml_metadata():  # the QoS, as YAML
            connection = writer.add_connection(
                name, msgtype, typestore=TYPESTORE, offered_qos_profiles=[profile]
            )
        self._topics[name] = (connection, msgtype)
        self.counts[name] = 0
        return name

    def write(self, topic: str, log_time_ns: int, msg: object) -> None:
        """Serialize ``msg``, a rosbags message of the topic's type, and write it.

        Args:
            topic: an added topic.
            log_time_ns: receive time, ns since epoch.
            msg: e.g. ``msg_class('sensor_msgs/msg/JointState')(...)``.

        """
        connection, msgtype = self._connection(topic)
        found = getattr(type(msg), '__msgtype__', None)
        if found != msgtype:
            msg_ = (
                f'{self.path}: topic {connection.topic!r} carries {msgtype}, '
                f'found a {found or type(msg).__name__}'
            )
            raise BagError(msg_)
        try:
            data = TYPESTORE.serialize_cdr(msg, msgtype)
        except (
            SerdeError,
            AttributeError,
            TypeError,
            ValueError,
            struct.error,
            OverflowError,
        ) as err:
            msg_ = (
                f'{self.path}: cannot serialize the {msgtype} for {connection.topic!r}: '
                f'{one_line(err)}'
            )
            raise BagError(msg_) from err
        self._put(connection, log_time_ns, data)

    def write_raw(self, topic: str, log_time_ns: int, cdr: bytes | bytearray | memoryview) -> None:
        """Write serialized CDR bytes as is, e.g. from an rclpy ``raw=True`` subscription."""
        connection, _ = self._connection(topic)
        if not isinstance(cdr, (bytes, bytearray, memoryview)) or len(cdr) < 4:
            found = (
                f'{len(cdr)} bytes'
                if isinstance(cdr, (bytes, bytearray, memoryview))
                else type(cdr).__name__
            )
            msg = (
                f'{self.path}: raw message for {connection.topic!r} is not CDR: '
                f'expected >= 4 bytes, found {found}'
            )
            raise BagError(msg)
        self._put(connection, log_time_ns, bytes(cdr))

    def close(self) -> None:
        """Finish the storage file and write metadata.yaml."""
        writer = self._require_open()
        self._writer = None
        try:
            with _libyaml_metadata():
                writer.close()
        except (WriterError, OSError) as err:
            msg = f'{self.path}: cannot finish the bag: {one_line(err)}'
            raise BagError(msg) from err

    def __enter__(self) -> Self:
        """Open the bag."""
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Close the bag; after an exception, leave what was written without metadata.yaml."""
        if self._writer is None:
            return
        if exc_type is None:
            self.close()
        else:
            writer, self._writer = self._writer, None
            writer.abort()

    def _require_open(self) -> Writer:
        """Return the open rosbags writer, or raise BagError."""
        if self._writer is None:
            msg = (
                f'{self.path}: the bag is not open; '
                'expected `with BagWriter(...) as bag:` or open()'
            )
            raise BagError(msg)
        return self._writer

    def _connection(self, topic: str) -> tuple[Connection, str]:
        """The connection and type of an added topic; BagError lists the added topics."""
        self._require_open()
        name = topic if topic.startswith('/') else f'/{topic}'
        if name not in self._topics:
            msg = (
                f'{self.path}: topic {topic!r} was not added; expected add_topic() first, '
                f'added: {sorted(self._topics)}'
            )
            raise BagError(msg)
        return self._topics[name]

    def _put(self, connection: Connection, log_time_ns: int, data: bytes | memoryview) -> None:
        """Check the log time (any integer, numpy's included) and hand the CDR bytes to rosbags."""
        try:
            stamp = -1 if isinstance(log_time_ns, bool) else operator.index(log_time_ns)
        except TypeError:
            stamp = -1
        if not 0 <= stamp < _MAX_TIME:
            msg = (
                f'{self.path}: log time for {connection.topic!r} must be an integer of ns '
                f'in [0, 2**63), found {log_time_ns!r}'
            )
            raise BagError(msg)
        self._require_open().write(connection, stamp, data)
        self.counts[connection.topic] += 1


def _qos_profile(qos: str | Qos) -> Qos:
    """Resolve a QoS preset name or pass a rosbags Qos through."""
    if isinstance(qos, Qos):
        return qos
    if qos in QOS_PRESETS:
        return QOS_PRESETS[qos]
    msg = f'QoS {qos!r} is not known: expected one of {sorted(QOS_PRESETS)} or a rosbags Qos'
    raise BagError(msg)


def refuse_existing(path: str | Path | None, *, force: bool) -> None:
    """BagError if ``path`` exists and ``force`` is not given: nothing is overwritten unasked.

    The one check of every output the package writes (bags, CSV, PNG, params files).
    """
    if path is not None and Path(path).exists() and not force:
        msg = f'{path} exists already, not overwriting (use --force)'
        raise BagError(msg)


def remove_bag(path: Path) -> None:
    """Remove an existing bag directory, refusing anything that does not look like a bag."""
    entries = list(path.iterdir()) if path.is_dir() else None
    is_bag = (
        entries is not None
        and not any(e.is_dir() for e in entries)
        and (
            not entries
            or any(e.name == 'metadata.yaml' or e.suffix in ('.mcap', '.db3') for e in entries)
        )
    )
    if not is_bag:
        msg = (
            f'{path} is not a bag directory (expected metadata.yaml or .mcap/.db3 files and no '
            'subfolders), not removing it even with --force'
        )
        raise BagError(msg)
    shutil.rmtree(path)


class _LibYaml:
    """What rosbags' ``Writer.close`` asks of ruamel's ``YAML(typ='safe')``, by PyYAML's libyaml.

    The same documents (the QoS of each topic, metadata.yaml and the MCAP's metadata
    record: ruamel's pure-Python emitter took 30-80 ms of a bag's fixed cost, on the
    machine of docs/BENCHMARKS.md); only the line breaks of a long scalar differ.
    """

    def __init__(self, typ: str = 'safe') -> None:
        self.typ = typ
        self.default_flow_style = False

    def dump(self, data: Any, stream: IO[str]) -> None:  # noqa: ANN401 - rosbags' metadata
        """Write ``data`` as YAML to ``stream``, keys in their order."""
        yaml.dump(data, stream, Dumper=getattr(yaml, 'CSafeDumper', yaml.SafeDumper),
                  default_flow_style=self.default_flow_style, sort_keys=False,
                  allow_unicode=True)


_YAML_SWAP = threading.Lock()


@contextmanager
def _libyaml_metadata() -> Iterator[None]:
    """Inside the block, rosbags' writer dumps its metadata with :class:`_LibYaml`."""
    with _YAML_SWAP:
        before = getattr(rosbags.rosbag2.writer, 'YAML', None)
        if before is not None:
            rosbags.rosbag2.writer.YAML = _LibYaml  # type: ignore[attr-defined,misc]
        try:
            yield
        finally:
            if before is not None:
                rosbags.rosbag2.writer.YAML = before  # type: ignore[attr-defined]
