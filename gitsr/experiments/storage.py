"""Where an experiment's results live: a folder or a URI, read and written through ``pyarrow.fs`` (as Ray's own
storage is), from whichever node runs a trial.

A URI (``s3://bucket/path``, ``gs://bucket/path``, ``hdfs://...``, ``file:///path``) is opened by every node
itself. A local path is the driver's folder: a node that sees the same folder (the driver's own node, or a
shared filesystem: the node reads the token the driver wrote there) writes it directly; any other node
writes it through :class:`DriverFolder`, a Ray actor on the driver's node that serves that folder as a
``pyarrow.fs`` filesystem (:class:`DriverFolderHandler`). Either way the trial code sees one
``pyarrow.fs.FileSystem`` and copies with ``pyarrow.fs.copy_files``.
"""

from __future__ import annotations

import io
import json
import os
import secrets
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.fs as pafs

__all__ = ["Storage", "StorageSpec", "DriverFolder", "DriverFolderHandler", "is_uri", "TOKEN_FILE"]

#: written by the driver into a local storage folder: a node that reads the same token sees the same folder
TOKEN_FILE = ".storage-token"


def is_uri(location: str) -> bool:
    """``s3://...``, ``gs://...``, ``file:///...``: a location with a scheme (not a plain path)."""
    return "://" in location


class Storage:
    """One experiment's storage: paths relative to its root, on one ``pyarrow.fs`` filesystem.

    Args:
        filesystem: a ``pyarrow.fs.FileSystem``.
        root: the experiment's folder on it.
        where: the location as the user wrote it (for messages).
    """

    def __init__(self, filesystem: Any, root: str, where: str, via: str = "direct") -> None:
        self.fs, self.root, self.where = filesystem, root.rstrip("/"), where
        self.via = via  #: ``"direct"``, or ``"through the driver's node"`` (:class:`DriverFolder`)

    @classmethod
    def open(cls, location: str) -> "Storage":
        """A local folder (made absolute) or a URI; a scheme ``pyarrow.fs`` does not know is a ``ValueError``."""
        if not is_uri(location):
            path = str(Path(location).resolve())
            return cls(pafs.LocalFileSystem(), path, path)
        try:
            filesystem, root = pafs.FileSystem.from_uri(location)
        except Exception as exc:  # ArrowInvalid (unknown scheme), OSError (no such bucket, no credentials)
            raise ValueError(f"storage {location!r}: pyarrow.fs cannot open it: {' '.join(str(exc).split())[:300]}") \
                from None
        return cls(filesystem, root, location)

    def path(self, rel: str = "") -> str:
        """``rel`` on the filesystem (a root of ``""``: the filesystem's own paths are relative)."""
        if not rel:
            return self.root
        return f"{self.root}/{rel}".rstrip("/") if self.root else rel.rstrip("/")

    def url(self, rel: str = "") -> str:
        """``rel`` as the user would write it: below the location they gave."""
        return f"{self.where.rstrip('/')}/{rel}" if rel else self.where

    def exists(self, rel: str) -> bool:
        return self.fs.get_file_info(self.path(rel)).type != pafs.FileType.NotFound

    def read_bytes(self, rel: str) -> bytes | None:
        """The file's bytes, ``None`` where there is none."""
        if not self.exists(rel):
            return None
        with self.fs.open_input_stream(self.path(rel)) as f:
            return f.readall()

    def read_json(self, rel: str) -> Any:
        """The file's JSON, ``None`` where there is none or it is not JSON (a write cut short)."""
        data = self.read_bytes(rel)
        try:
            return None if data is None else json.loads(data)
        except ValueError:
            return None

    def write_bytes(self, rel: str, data: bytes) -> None:
        """Written under a temporary name and moved into place: a reader sees the old file or the new one."""
        target = self.path(rel)
        if "/" in target:
            self.fs.create_dir(target.rsplit("/", 1)[0], recursive=True)
        tmp = f"{target}.{secrets.token_hex(4)}.part"
        with self.fs.open_output_stream(tmp) as f:
            f.write(data)
        self.fs.move(tmp, target)

    def write_text(self, rel: str, text: str) -> None:
        self.write_bytes(rel, text.encode())

    def upload(self, local: str | os.PathLike, rel: str, live: bool = False) -> None:
        """A local file or folder copied to ``rel`` (files of the same names replaced).

        ``live``: the folder is still being written (a run that saves checkpoints as ``.<name>.<pid>.tmp`` and
        renames them into place): its hidden ``.tmp`` files are left out, and a file that is gone by the time
        it is read is skipped, where ``pyarrow.fs.copy_files`` would fail on it.
        """
        local = Path(local)
        if local.is_file():
            self.write_bytes(rel, local.read_bytes())
            return
        if not live:
            self.fs.create_dir(self.path(rel), recursive=True)
            pafs.copy_files(str(local), self.path(rel), source_filesystem=pafs.LocalFileSystem(),
                            destination_filesystem=self.fs, use_threads=False)
            return
        for path in sorted(local.rglob("*")):
            if path.is_symlink() or not path.is_file() or (path.name.startswith(".") and path.name.endswith(".tmp")):
                continue
            try:
                data = path.read_bytes()
            except FileNotFoundError:  # renamed or removed since it was listed
                continue
            self.write_bytes(f"{rel}/{path.relative_to(local).as_posix()}", data)

    def download(self, rel: str, local: str | os.PathLike) -> None:
        """``rel`` (a file or a folder) copied to the local path ``local``."""
        Path(local).parent.mkdir(parents=True, exist_ok=True)
        pafs.copy_files(self.path(rel), str(local), source_filesystem=self.fs,
                        destination_filesystem=pafs.LocalFileSystem(), use_threads=False)

    def fetch(self, local: str | os.PathLike, skip: tuple[str, ...] = (".ckpt", "/wandb/")) -> int:
        """Every file of the storage copied below the local folder ``local`` but those whose path ends with or
        holds one of ``skip`` (default: checkpoints and W&B runs, which a report does not read) and the token;
        how many."""
        infos = self.fs.get_file_info(pafs.FileSelector(self.root, allow_not_found=True, recursive=True))
        count = 0
        for info in infos:
            rel = info.path[len(self.root):].lstrip("/") if self.root else info.path
            if info.type != pafs.FileType.File or rel == TOKEN_FILE or any(rel.endswith(s) or s in f"/{rel}" for s in skip):
                continue
            target = Path(local) / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            with self.fs.open_input_stream(info.path) as f:
                target.write_bytes(f.readall())
            count += 1
        return count

    def listdir(self, rel: str) -> list[str]:
        """Names directly in folder ``rel`` (none where it does not exist)."""
        infos = self.fs.get_file_info(pafs.FileSelector(self.path(rel), allow_not_found=True))
        return sorted(info.base_name for info in infos)

    def delete(self, rel: str) -> None:
        """A file or a folder and all it holds; nothing where there is none."""
        kind = self.fs.get_file_info(self.path(rel)).type
        if kind == pafs.FileType.Directory:
            self.fs.delete_dir(self.path(rel))
        elif kind != pafs.FileType.NotFound:
            self.fs.delete_file(self.path(rel))


@dataclass
class StorageSpec:
    """What a trial needs to open its experiment's storage on any node (picklable: sent with each Ray task).

    Args:
        location: the experiment's folder: a URI, or an absolute path on the driver's machine.
        token: the token the driver wrote into a local folder (``TOKEN_FILE``); ``None`` for a URI.
        server: the :class:`DriverFolder` actor serving a local folder to nodes that do not see it.
    """

    location: str
    token: str | None = None
    server: Any = None

    @classmethod
    def for_driver(cls, location: str, server: Any = None) -> "StorageSpec":
        """On the driver: for a local folder, write a fresh token into it (the nodes that read it back share it)."""
        if is_uri(location):
            Storage.open(location)  # an unknown scheme fails here, before any trial
            return cls(location)
        folder = Path(location).resolve()
        folder.mkdir(parents=True, exist_ok=True)
        token = secrets.token_hex(16)
        (folder / TOKEN_FILE).write_text(token)
        return cls(str(folder), token, server)

    def sees_folder(self) -> bool:
        """Whether this node sees the driver's folder itself (the token there is this run's)."""
        try:
            return (Path(self.location) / TOKEN_FILE).read_text() == self.token
        except OSError:
            return False

    def open(self) -> Storage:
        """The storage, opened on this node: directly where it can be, else through the driver's node."""
        if self.token is None or self.sees_folder():
            return Storage.open(self.location)
        if self.server is None:
            raise RuntimeError(f"node {socket.gethostname()} cannot see the experiment folder {self.location} and no "
                               "server of it was started: give the experiment a storage every node reaches "
                               "(a shared folder or a URI such as s3://bucket/path)")
        return Storage(pafs.PyFileSystem(DriverFolderHandler(self.server)), "", f"{self.location} (driver's node)",
                       via="through the driver's node")


class DriverFolder:
    """A folder of the driver's machine, served to the other nodes (run as a Ray actor on the driver's node).

    Paths are relative to the folder; ``..`` cannot leave it (``pyarrow.fs.SubTreeFileSystem``).
    """

    def __init__(self, folder: str) -> None:
        self.fs = pafs.SubTreeFileSystem(folder, pafs.LocalFileSystem())

    def info(self, paths: list[str]) -> list[tuple]:
        return [_info_tuple(i) for i in self.fs.get_file_info(paths)]

    def select(self, base_dir: str, allow_not_found: bool, recursive: bool) -> list[tuple]:
        selector = pafs.FileSelector(base_dir, allow_not_found=allow_not_found, recursive=recursive)
        return [_info_tuple(i) for i in self.fs.get_file_info(selector)]

    def call(self, method: str, *args: Any, **kwargs: Any) -> None:
        if method not in ("create_dir", "delete_dir", "delete_dir_contents", "delete_file", "move", "copy_file"):
            raise ValueError(f"not a filesystem operation: {method}")
        getattr(self.fs, method)(*args, **kwargs)

    def read(self, path: str) -> bytes:
        with self.fs.open_input_stream(path) as f:
            return f.readall()

    def write(self, path: str, data: bytes, append: bool = False) -> None:
        opener = self.fs.open_append_stream if append else self.fs.open_output_stream
        with opener(path) as f:
            f.write(data)


def _info_tuple(info: Any) -> tuple:
    # pyarrow's FileInfo does not pickle: (path, type, size, mtime_ns) goes over Ray
    return info.path, int(info.type), info.size, info.mtime_ns


class _Upload(io.BytesIO):
    """An output stream of :class:`DriverFolderHandler`: the bytes go to the driver's node when it is closed."""

    def __init__(self, server: Any, path: str, append: bool) -> None:
        super().__init__()
        self.server, self.target, self.append = server, path, append

    def close(self) -> None:
        if not self.closed:
            import ray

            ray.get(self.server.write.remote(self.target, self.getvalue(), self.append))
        super().close()


def _infos(rows: list[tuple]) -> list:
    return [pafs.FileInfo(p, type=pafs.FileType(t), size=s, mtime_ns=m) for p, t, s, m in rows]


class DriverFolderHandler(pafs.FileSystemHandler):
    """A ``pyarrow.fs.FileSystemHandler`` over a :class:`DriverFolder` actor: ``pyarrow.fs.PyFileSystem(handler)``
    is then a filesystem like any other (``copy_files``, streams, listings). A file's bytes travel whole, in
    Ray's object store, when it is read or closed after writing."""

    def __init__(self, server: Any) -> None:
        self.server = server

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DriverFolderHandler) and other.server == self.server

    def __reduce__(self):  # the filesystem itself can be sent to another task
        return DriverFolderHandler, (self.server,)

    def get_type_name(self) -> str:
        return "gitsr-driver-folder"

    def normalize_path(self, path: str) -> str:
        return path

    def get_file_info(self, paths: list[str]) -> list:
        import ray

        return _infos(ray.get(self.server.info.remote(list(paths))))

    def get_file_info_selector(self, selector: Any) -> list:
        import ray

        return _infos(ray.get(self.server.select.remote(selector.base_dir, selector.allow_not_found,
                                                        selector.recursive)))

    def _call(self, method: str, *args: Any, **kwargs: Any) -> None:
        import ray

        ray.get(self.server.call.remote(method, *args, **kwargs))

    def create_dir(self, path: str, recursive: bool) -> None:
        self._call("create_dir", path, recursive=recursive)

    def delete_dir(self, path: str) -> None:
        self._call("delete_dir", path)

    def delete_dir_contents(self, path: str, missing_dir_ok: bool = False) -> None:
        self._call("delete_dir_contents", path, missing_dir_ok=missing_dir_ok)

    def delete_root_dir_contents(self) -> None:
        self._call("delete_dir_contents", "", accept_root_dir=True)

    def delete_file(self, path: str) -> None:
        self._call("delete_file", path)

    def move(self, src: str, dest: str) -> None:
        self._call("move", src, dest)

    def copy_file(self, src: str, dest: str) -> None:
        self._call("copy_file", src, dest)

    def open_input_stream(self, path: str) -> Any:
        import ray

        return pa.BufferReader(ray.get(self.server.read.remote(path)))

    def open_input_file(self, path: str) -> Any:
        return self.open_input_stream(path)

    def open_output_stream(self, path: str, metadata: Any) -> Any:
        return pa.PythonFile(_Upload(self.server, path, append=False), mode="w")

    def open_append_stream(self, path: str, metadata: Any) -> Any:
        return pa.PythonFile(_Upload(self.server, path, append=True), mode="w")
