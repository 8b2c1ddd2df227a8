"""Files replaced all or nothing, for every part of the project that writes one.

A file is written under a temporary name beside its final one, flushed to disk (fsync), renamed over
the final name, and the rename is flushed too (fsync of the directory): a reader sees the old file
or the new one, never a part, and after a crash or power loss the name holds one of them whole. A
write that fails leaves the old file and no temporary one.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any, Iterator

from generators.dataset.space import no_space_error

TMP_SUFFIX = ".tmp"


def fsync_file(path: str | os.PathLike) -> None:
    """Flush what was written to `path` (by any process or library) to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Rename the complete, flushed file `tmp` to `path` (replacing it) and flush the rename."""
    os.replace(tmp, path)
    try:
        fd = os.open(Path(path).parent, os.O_RDONLY)
    except OSError:
        return  # a directory that cannot be opened cannot be flushed; the rename is done all the same
    try:
        os.fsync(fd)
    except OSError:
        pass  # file systems without directory fsync (some network ones) order the rename themselves
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = TMP_SUFFIX) -> Iterator[Path]:
    """A temporary name beside `path` for the block to write (`path.name + suffix`: keep the real
    extension last where a writer picks the format from it, e.g. ".tmp.png"); when the block ends,
    the file is flushed and renamed to `path`; when it raises, the file is deleted."""
    path = Path(path)
    tmp = path.with_name(path.name + suffix)
    try:
        yield tmp
        fsync_file(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    publish(tmp, path)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Replace `path` with `data`, all or nothing."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace `path` with `text` (UTF-8), all or nothing."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_json_atomic(path: str | os.PathLike, obj: Any, **dump_options: Any) -> None:
    """Replace `path` with `obj` as JSON (indent 1 unless `dump_options` say otherwise), all or
    nothing; a full disk raises DiskFullError naming the file."""
    dump_options.setdefault("indent", 1)
    try:
        with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, **dump_options)
    except OSError as exc:
        raise no_space_error(Path(path), exc) or exc
