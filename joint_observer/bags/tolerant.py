"""Read a damaged bag as far as it goes, and say how far that was.

Chosen form: ``read_messages_tolerant(path, topics) -> (list[BagMessage], ReadReport)``.
A list rather than an iterator, because whether a file is damaged is only known once it
has been read to the end, and the report should be whole when the caller gets it.

A bag is first read strictly (rosbags, through the index). If that fails on an MCAP
file, the file is scanned front to back instead (:mod:`joint_observer.bags.mcap_scan`),
which returns every complete message before the damage, including those at the front
of a chunk cut by the end of the file. A damaged sqlite3 bag returns the messages read
before the error. A path that is not a bag at all, a missing topic or an unknown message
type still raises BagError: they are not damage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat

from joint_observer.bags.mcap_scan import McapScan, Status, scan_mcap
from joint_observer.bags.message_reader import BagMessage, iterate_source
from joint_observer.bags.source import BagSource, DamagedBagError, resolve
from joint_observer.bags.topics import metadata_topics, select
from joint_observer.bags.types import Decoder

if TYPE_CHECKING:
    from collections.abc import Callable, Iterable
    from pathlib import Path

_RANK = {'complete': 0, 'truncated': 1, 'corrupt': 2}
_FORMATS = {'ros2msg': MessageDefinitionFormat.MSG, 'ros2idl': MessageDefinitionFormat.IDL}


@dataclass(frozen=True)
class ReadReport:
    """How a tolerant read went.

    Attributes:
        path: the bag that was read.
        messages: number of complete messages returned.
        expected: number the metadata.yaml promises for the topics read, None if unknown.
        status: 'complete', 'truncated' (the file ends early) or 'corrupt'.
        detail: one line on where and how the file is damaged; '' when complete.

    """

    path: Path
    messages: int
    expected: int | None
    status: Status
    detail: str = ''

    @property
    def complete(self) -> bool:
        """True if the bag was read to its proper end without damage."""
        return self.status == 'complete'

    @property
    def truncated(self) -> bool:
        """True if the file ends early (e.g. the recorder was killed)."""
        return self.status == 'truncated'

    @property
    def corrupt(self) -> bool:
        """True if a record or message in the file is damaged."""
        return self.status == 'corrupt'

    def __str__(self) -> str:
        """One line: what was read, of how many, and the damage."""
        of = f' of {self.expected}' if self.expected is not None else ''
        text = f'{self.path}: {self.status}, read {self.messages}{of} messages'
        return f'{text}; {self.detail}' if self.detail else text


def read_messages_tolerant(
    path: str | Path,
    topics: Iterable[str] | None = None,
) -> tuple[list[BagMessage], ReadReport]:
    """Read all complete messages of a bag, damaged or not, in log-time order, with a report.

    Raises:
        BagError: the path is not a bag, a requested topic is not in its metadata.yaml, or a
            message type is unknown.

    """
    source = resolve(path)
    expected, wanted = _expectations(source, topics)
    messages: list[BagMessage] = []
    try:
        messages.extend(iterate_source(source, topics))
    except DamagedBagError as err:
        if source.storage_id != 'mcap':
            return messages, ReadReport(source.path, len(messages), expected, 'corrupt', str(err))
        return _salvage(source, wanted, expected, str(err))
    return messages, ReadReport(source.path, len(messages), expected, 'complete')


def _expectations(
    source: BagSource, topics: Iterable[str] | None
) -> tuple[int | None, Callable[[str], bool]]:
    """The message count metadata.yaml promises for ``topics``, and a topic filter."""
    if topics is not None and isinstance(topics, str):
        topics = [topics]
    names = None if topics is None else set(topics)
    if source.metadata is None:
        if names is None:
            return None, lambda _: True
        names |= {n if n.startswith('/') else f'/{n}' for n in names}
        return None, names.__contains__
    known = metadata_topics(source)
    chosen = select(source, known, names)
    return sum(known[n].count for n in chosen), chosen.__contains__


def _salvage(
    source: BagSource,
    wanted: Callable[[str], bool],
    expected: int | None,
    strict_error: str,
) -> tuple[list[BagMessage], ReadReport]:
    """Scan each MCAP file of the bag front to back and keep the complete messages."""
    messages: list[BagMessage] = []
    status: Status = 'complete'
    details = []
    for file in source.files:
        scan = scan_mcap(file)
        file_status, detail = _decode(source, scan, wanted, messages)
        if file_status != 'complete':
            details.append(f'{file.name}: {detail}')
        if _RANK[file_status] > _RANK[status]:
            status = file_status
    if status == 'complete':  # the records are whole, but the index or summary is not
        status, details = 'corrupt', [f'{strict_error}; every record read front to back is whole']
    messages.sort(key=lambda m: m.log_time)
    return messages, ReadReport(source.path, len(messages), expected, status, '; '.join(details))


def _decode(
    source: BagSource,
    scan: McapScan,
    wanted: Callable[[str], bool],
    out: list[BagMessage],
) -> tuple[Status, str]:
    """Deserialize the scanned messages of the wanted topics into ``out``, up to a bad one."""
    used = {c.schema_id for c in scan.channels.values() if wanted(c.topic)}
    definitions = {  # only the wanted topics' types: another topic's need not parse
        schema.name: MessageDefinition(
            _FORMATS.get(schema.encoding, MessageDefinitionFormat.NONE),
            schema.data.decode('utf-8', errors='replace'),
        )
        for schema_id, schema in scan.schemas.items()
        if schema_id in used
    }
    decoder = Decoder(str(source.path), definitions)
    for message in scan.messages:
        channel = scan.channels[message.channel_id]
        if not wanted(channel.topic):
            continue
        schema = scan.schemas.get(channel.schema_id)
        if schema is None or channel.message_encoding != 'cdr':
            return 'corrupt', (
                f'channel {channel.topic!r} has schema id {channel.schema_id} and encoding '
                f"{channel.message_encoding!r}, expected a defined schema and 'cdr'"
            )
        decoder.check(channel.topic, schema.name)
        try:
            msg = decoder.decode(channel.topic, schema.name, message.log_time, message.data)
        except DamagedBagError as err:
            return 'corrupt', str(err)
        out.append(
            BagMessage(channel.topic, schema.name, message.log_time, msg, bytes(message.data))
        )
    return scan.status, scan.detail
