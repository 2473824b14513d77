"""Read any rosbag2 (MCAP or sqlite3 storage) or bare .mcap/.db3 file with rosbags.

``read_messages`` is strict and streaming: it yields in log-time order and raises a
BagError the moment the bag turns out to be damaged, saying how many messages were
yielded before; :mod:`joint_observer.bags.tolerant` recovers what a damaged MCAP holds.
The topics a bag lists are :mod:`joint_observer.bags.topics`; those it holds on disk,
:mod:`joint_observer.bags.discovery`.
"""

from __future__ import annotations

import sqlite3
import struct
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING

from rosbags.rosbag2 import Reader, ReaderError

from joint_observer.bags.source import BagSource, DamagedBagError, one_line, resolve
from joint_observer.bags.topics import select, topics_of
from joint_observer.bags.types import Decoder
from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator
    from pathlib import Path

    from rosbags.interfaces import Connection

# What rosbags and the libraries under it raise on a damaged file.
READ_ERRORS = (
    ReaderError,
    OSError,
    sqlite3.Error,
    struct.error,
    EOFError,
    KeyError,
    IndexError,
    TypeError,
    ValueError,
    AttributeError,
)


@dataclass(frozen=True, slots=True)
class BagMessage:
    """One message: topic, type, log time (ns since epoch), deserialized message, CDR bytes."""

    topic: str
    msgtype: str
    log_time: int
    msg: object
    raw: bytes


@contextmanager
def open_reader(source: BagSource) -> Iterator[Reader]:
    """Open a rosbags Reader on ``source``, turning its failures into one-line BagErrors."""
    try:
        reader = Reader(source.reader_path)
        reader.open()
    except BagError:
        raise
    except READ_ERRORS as err:
        msg = (
            f'{source.reader_path}: cannot read the {source.storage_id} bag, it is corrupt or '
            f'truncated: {one_line(err)}'
        )
        if source.storage_id == 'mcap':
            msg += ' (read_messages_tolerant() recovers the complete messages)'
        raise DamagedBagError(msg) from err
    try:
        yield reader
    finally:
        reader.close()


def read_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Yield the messages of a bag in log-time order, deserialized with the Jazzy typestore.

    Args:
        path: a rosbag2 directory (storage detected from metadata.yaml), a folder holding a
            single .mcap/.db3 file, or a bare .mcap/.db3 file.
        topics: topic names to read ('joint_states' matches '/joint_states'); None reads all.

    Raises:
        BagError: the path is not a bag, a topic is missing, a type is unknown, or the
            bag is damaged (the message says after how many messages). A bad path is
            refused at the call; the rest when iteration starts or reaches the damage.

    """
    return iterate_source(resolve(path), topics)


def iterate_source(source: BagSource, topics: Iterable[str] | None) -> Iterator[BagMessage]:
    """Stream the messages of a resolved bag (the generator behind ``read_messages``)."""
    with open_reader(source) as reader:
        chosen = select(source, topics_of(source, reader.connections), topics)
        connections = [c for c in reader.connections if c.topic in chosen]
        decoder = Decoder(str(source.path), {c.msgtype: c.msgdef for c in connections})
        for conn in connections:
            decoder.check(conn.topic, conn.msgtype)
        for count, (conn, log_time, raw) in enumerate(raw_messages(source, reader, connections)):
            try:
                msg = decoder.decode(conn.topic, conn.msgtype, log_time, raw)
            except DamagedBagError as err:
                raise damaged_after(source, count, err) from err
            yield BagMessage(conn.topic, conn.msgtype, log_time, msg, raw)


def raw_messages(
    source: BagSource,
    reader: Reader,
    connections: list[Connection],
) -> Iterator[tuple[Connection, int, bytes]]:
    """Yield (connection, log time ns, CDR bytes) in log-time order; DamagedBagError on damage."""
    stream = reader.messages(connections=connections) if connections else iter(())
    count = 0
    while True:
        try:
            item = next(stream, None)
        except READ_ERRORS as err:
            raise damaged_after(source, count, err) from err
        if item is None:
            return
        yield item[0], item[1], bytes(item[2])
        count += 1


def damaged_after(source: BagSource, count: int, err: Exception) -> DamagedBagError:
    """The error for a bag found damaged after ``count`` good messages."""
    msg = (
        f'{source.path}: the bag is corrupt after {count} good messages: {one_line(err)} '
        '(read_messages_tolerant() returns them with a report)'
    )
    return DamagedBagError(msg)


