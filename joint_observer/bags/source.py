"""Find out what a path holds: a rosbag2 directory (MCAP or sqlite3) or a bare bag file.

Every way a path can fail to be a bag is refused here with a one-line BagError, before
any reader is opened: missing path, a folder with no metadata.yaml and no bag file, a
corrupt metadata.yaml, a file that is not MCAP or SQLite.

A command that reads a bag several times (its topics, a topic, another topic) resolves
it once with :func:`open_bag` and hands the :class:`BagSource` on instead of the path: a
source is a path (``os.fspath``, ``str``) that every reader takes, remembers what was
read of it (:meth:`BagSource.remember`) and, inside ``with``, keeps its storage files
open (:meth:`BagSource.reading`). So a bag's metadata.yaml is parsed once and each of its
files opened once per command.
"""

from __future__ import annotations

import shlex
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import IO, TYPE_CHECKING, Any, TypeVar

import yaml

from joint_observer.core.errors import BagError

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator
    from types import TracebackType

#: the C parser where PyYAML has libyaml (10x faster, the same documents)
_YAML_LOADER = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
T = TypeVar('T')
_STREAMS = '_streams'  # the memo's key of the open storage files, inside ``with``

MCAP_MAGIC = b'\x89MCAP0\r\n'
ROS1_MAGIC = b'#ROSBAG V'
SQLITE_MAGIC = b'SQLite format 3\x00'
STORAGE_SUFFIX = {'.mcap': 'mcap', '.db3': 'sqlite3'}
MAGIC = {'mcap': MCAP_MAGIC, 'sqlite3': SQLITE_MAGIC}
METADATA_VERSION_MAX = 9
EXPECTED = 'expected a rosbag2 directory (metadata.yaml + .mcap/.db3) or a .mcap/.db3 file'


class DamagedBagError(BagError):
    """The bag is a bag, but its content is truncated or corrupt."""


def one_line(text: object) -> str:
    """Collapse whitespace so an error message from a library fits on one line."""
    return ' '.join(str(text).split())


@dataclass(frozen=True)
class BagSource:
    """A resolved bag: its storage, its storage files and its metadata.yaml, if any.

    A path too (``os.fspath`` and ``str`` give :attr:`path`), which every reader of the
    package takes in place of the bag's path; ``memo`` holds what has been read of it.
    """

    path: Path
    storage_id: str
    files: tuple[Path, ...]
    metadata: dict[str, Any] | None
    memo: dict[Any, Any] = field(default_factory=dict, compare=False, repr=False, hash=False)

    @property
    def reader_path(self) -> Path:
        """The path to hand to rosbags: the directory if it has metadata.yaml, else the file."""
        return self.path if self.metadata is not None else self.files[0]

    def __fspath__(self) -> str:
        """The bag's path."""
        return str(self.path)

    def __str__(self) -> str:
        """The bag's path, as messages name it."""
        return str(self.path)

    def remember(self, key: object, read: Callable[[], T]) -> T:
        """``read()`` the first time ``key`` is asked for, what it gave after that."""
        if key not in self.memo:
            self.memo[key] = read()
        return self.memo[key]  # type: ignore[no-any-return]

    @contextmanager
    def reading(self, file: Path) -> Iterator[IO[bytes]]:
        """``file`` (one of :attr:`files`) open for reading at its start.

        Inside ``with source:`` the file is opened once and kept open until the block
        ends; outside, it is opened for the block and closed after it.
        """
        streams: dict[Path, IO[bytes]] | None = self.memo.get(_STREAMS)
        if streams is None:
            with file.open('rb') as stream:
                yield stream
            return
        stream = streams.get(file)
        if stream is None:
            stream = streams[file] = file.open('rb')
        stream.seek(0)
        yield stream

    def __enter__(self) -> BagSource:  # noqa: PYI034 - a frozen dataclass, not subclassed
        """Keep the storage files open (:meth:`reading`) until the block ends."""
        self.memo.setdefault(_STREAMS, {})
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        """Close the files kept open and forget what was read."""
        streams = self.memo.pop(_STREAMS, {})
        self.memo.clear()
        for stream in streams.values():
            stream.close()


@contextmanager
def open_bag(path: str | Path | BagSource) -> Iterator[BagSource]:
    """Resolve a bag for a command that reads it more than once, in a ``with`` block.

    As :func:`resolve`; its storage files stay open from the magic check on (each opened
    once) until the block ends, and what was read of it is forgotten then. A
    :class:`BagSource` is given as it is, left open (its own opener closes it).
    """
    if isinstance(path, BagSource):
        yield path
        return
    with resolve(path, keep_open=True) as source:
        yield source


def resolve(path: str | Path | BagSource, *, keep_open: bool = False) -> BagSource:
    """Resolve ``path`` to a :class:`BagSource`; BagError says why it is not a readable bag.

    A :class:`BagSource` is its own resolution. ``keep_open``: the source's files are kept
    open from the magic check on, until ``with source`` ends (:func:`open_bag`).
    """
    if isinstance(path, BagSource):
        return path
    path = Path(path)
    streams: dict[Path, IO[bytes]] | None = {} if keep_open else None
    try:
        source = _resolve(path, streams)
    except BaseException:
        for stream in (streams or {}).values():
            stream.close()
        raise
    if streams is not None:
        source.memo[_STREAMS] = streams
    return source


def _resolve(path: Path, streams: dict[Path, IO[bytes]] | None) -> BagSource:
    if not path.exists():
        msg = f'{path} does not exist: {EXPECTED}, found nothing at that path'
        raise BagError(msg)
    if path.is_file():
        storage = STORAGE_SUFFIX.get(path.suffix)
        refuse_ros1(path)
        if storage is None:
            msg = f'{path} is not a bag: {EXPECTED}, found a file with suffix {path.suffix!r}'
            raise BagError(msg)
        check_magic(path, storage, streams)
        return BagSource(path, storage, (path,), None)
    if (path / 'metadata.yaml').is_file():
        return _from_metadata(path, streams)
    return _from_folder(path, streams)


def ros1_command(file: Path) -> str:
    """The command line converting the ROS 1 bag ``file`` to a rosbag2 (MCAP) beside it."""
    dst = file.with_name(file.stem + '_ros2')
    return (f'rosbags-convert --src {shlex.quote(str(file))} --dst {shlex.quote(str(dst))} '
            '--dst-storage mcap --dst-typestore ros2_jazzy')


def refuse_ros1(file: Path) -> None:
    """BagError naming ``rosbags-convert`` if ``file`` is a ROS 1 bag (suffix or magic)."""
    with file.open('rb') as stream:
        head = stream.read(len(ROS1_MAGIC))
    if file.suffix == '.bag' or head == ROS1_MAGIC:
        msg = (f'{file} is a ROS 1 bag, not a rosbag2 one; convert it with rosbags (installed '
               f'with this package): {ros1_command(file)}')
        raise BagError(msg)


def check_magic(file: Path, storage: str, streams: dict[Path, IO[bytes]] | None = None
                ) -> None:
    """Raise BagError unless ``file`` starts like a ``storage`` ('mcap' or 'sqlite3') file.

    ``streams``: where to keep the file open (an MCAP file), else it is closed after.
    """
    magic = MAGIC[storage]
    if streams is not None and storage == 'mcap':
        stream = streams[file] = file.open('rb')
        head = stream.read(len(magic))
    else:
        with file.open('rb') as f:
            head = f.read(len(magic))
    if head != magic:
        found = 'an empty file' if not head else f'{head!r}'
        msg = (
            f'{file} is not a valid {storage} file: expected it to start with {magic!r}, '
            f'found {found}'
        )
        raise BagError(msg)


def _from_folder(path: Path, streams: dict[Path, IO[bytes]] | None) -> BagSource:
    """A folder without metadata.yaml (e.g. a recording that died): read its single bag file."""
    files = sorted(f for f in path.iterdir() if f.is_file() and f.suffix in STORAGE_SUFFIX)
    ros1 = sorted(f for f in path.iterdir() if f.is_file() and f.suffix == '.bag')
    if not files and len(ros1) == 1:
        refuse_ros1(ros1[0])
    if len(files) != 1:
        found = [f.name for f in sorted(path.iterdir())][:10]
        msg = (
            f'{path} is not a bag: expected metadata.yaml or exactly one .mcap/.db3 file in '
            f'it, found {found if found else "an empty folder"}'
        )
        raise BagError(msg)
    storage = STORAGE_SUFFIX[files[0].suffix]
    check_magic(files[0], storage, streams)
    return BagSource(path, storage, (files[0],), None)


def _from_metadata(path: Path, streams: dict[Path, IO[bytes]] | None) -> BagSource:
    """Read and check metadata.yaml: storage id, version and the storage files it names."""
    meta_path = path / 'metadata.yaml'
    info = load_metadata(meta_path)
    storage = info.get('storage_identifier')
    if storage not in MAGIC:
        msg = f"{meta_path}: expected storage_identifier 'mcap' or 'sqlite3', found {storage!r}"
        raise BagError(msg)
    version = info.get('version')
    if not isinstance(version, int) or not 1 <= version <= METADATA_VERSION_MAX:
        msg = (
            f'{meta_path}: expected a rosbag2 metadata version 1..{METADATA_VERSION_MAX}, '
            f'found {version!r}'
        )
        raise BagError(msg)
    names = info.get('relative_file_paths')
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        msg = (
            f'{meta_path}: expected relative_file_paths to be a list of file names, '
            f'found {names!r}'
        )
        raise BagError(msg)
    files = tuple(path / PurePath(name).name for name in names)
    if missing := [f.name for f in files if not f.is_file()]:
        msg = f'{meta_path} names storage files that are missing: {missing}'
        raise BagError(msg)
    if not info.get('compression_mode'):
        for file in files:
            check_magic(file, storage, streams)
    return BagSource(path, storage, files, info)


def load_metadata(meta_path: Path) -> dict[str, Any]:
    """Load ``rosbag2_bagfile_information`` from a metadata.yaml; BagError if it is corrupt."""
    try:
        document = yaml.load(meta_path.read_text(encoding='utf-8'), Loader=_YAML_LOADER)  # noqa: S506 - a safe loader
    except (yaml.YAMLError, UnicodeDecodeError) as err:
        msg = (
            f'{meta_path} is corrupt: expected rosbag2 metadata YAML, '
            f'found a parse error: {one_line(err)}'
        )
        raise BagError(msg) from err
    info = document.get('rosbag2_bagfile_information') if isinstance(document, dict) else None
    if not isinstance(info, dict):
        found = sorted(document) if isinstance(document, dict) else type(document).__name__
        msg = (
            f'{meta_path} is corrupt: expected a mapping with key '
            f"'rosbag2_bagfile_information', found {found}"
        )
        raise BagError(msg)
    return info
