"""Find out what a path holds: a rosbag2 directory (MCAP or sqlite3) or a bare bag file.

Every way a path can fail to be a bag is refused here with a one-line BagError, before
any reader is opened: missing path, a folder with no metadata.yaml and no bag file, a
corrupt metadata.yaml, a file that is not MCAP or SQLite.
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import yaml

from joint_observer.core.errors import BagError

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
    """A resolved bag: its storage, its storage files and its metadata.yaml, if any."""

    path: Path
    storage_id: str
    files: tuple[Path, ...]
    metadata: dict[str, Any] | None

    @property
    def reader_path(self) -> Path:
        """The path to hand to rosbags: the directory if it has metadata.yaml, else the file."""
        return self.path if self.metadata is not None else self.files[0]


def resolve(path: str | Path, *, magic: bool = True) -> BagSource:
    """Resolve ``path`` to a :class:`BagSource`; BagError says why it is not a readable bag.

    ``magic=False`` leaves the storage files' magic bytes unchecked (not opened): for a
    reader that checks them itself on the one open it reads the file through.
    """
    path = Path(path)
    if not path.exists():
        msg = f'{path} does not exist: {EXPECTED}, found nothing at that path'
        raise BagError(msg)
    if path.is_file():
        storage = STORAGE_SUFFIX.get(path.suffix)
        refuse_ros1(path)
        if storage is None:
            msg = f'{path} is not a bag: {EXPECTED}, found a file with suffix {path.suffix!r}'
            raise BagError(msg)
        if magic:
            check_magic(path, storage)
        return BagSource(path, storage, (path,), None)
    if (path / 'metadata.yaml').is_file():
        return _from_metadata(path, magic=magic)
    return _from_folder(path, magic=magic)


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


def check_magic(file: Path, storage: str) -> None:
    """Raise BagError unless ``file`` starts like a ``storage`` ('mcap' or 'sqlite3') file."""
    magic = MAGIC[storage]
    with file.open('rb') as stream:
        head = stream.read(len(magic))
    if head != magic:
        found = 'an empty file' if not head else f'{head!r}'
        msg = (
            f'{file} is not a valid {storage} file: expected it to start with {magic!r}, '
            f'found {found}'
        )
        raise BagError(msg)


def _from_folder(path: Path, *, magic: bool = True) -> BagSource:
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
    if magic:
        check_magic(files[0], storage)
    return BagSource(path, storage, (files[0],), None)


def _from_metadata(path: Path, *, magic: bool = True) -> BagSource:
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
    if magic and not info.get('compression_mode'):
        for file in files:
            check_magic(file, storage)
    return BagSource(path, storage, files, info)


def load_metadata(meta_path: Path) -> dict[str, Any]:
    """Load ``rosbag2_bagfile_information`` from a metadata.yaml; BagError if it is corrupt."""
    try:
        document = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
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
