"""An exclusive lock on an output directory, held while one `farm` command writes there.

    <dir>/.lock   flock()ed by the process writing <dir>, with its PID and command; deleted on release

Every command that writes a directory takes its lock before it touches anything in it (`farm generate`
and `farm render` each dataset directory, `farm export` each target, `farm train` its --out
checkpoint, `farm eval` its run directory), so two runs never interleave their files: the second is
refused, naming the directory and the holder's PID. The kernel drops a flock when the process holding
it ends, however it ends (kill -9 included), so a lock left by a dead process is free at once:
nothing stale has to be detected, aged or cleaned up (its file is simply locked again). Python opens
the descriptor close-on-exec, so no child process (ffmpeg, a simulator) inherits it and
holds it on past its parent.

This module lives in the dataset package because `hpt` may import only that package of `generators`
(DESIGN.md) and `farm train` needs the lock as much as the dataset writer does; `evaluation` uses it too.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
from pathlib import Path
from typing import Iterable, Iterator

LOCK_FILE = ".lock"


class OutputLockedError(ValueError):
    """Another process holds the lock of the directory this command would write."""


def make_output_directory(directory: Path) -> bool:
    """`mkdir -p directory`, or a clear error naming the file that stands where a directory must be;
    returns whether `directory` itself was made."""
    if directory.is_dir():
        return False
    try:
        directory.mkdir(parents=True)
    except FileExistsError:
        if directory.is_dir():
            return False  # made by another process just now
        raise NotADirectoryError(f"{directory} is a file, not a directory; choose another output directory "
                                 "(or move the file away)") from None
    except NotADirectoryError:
        blocking = next(p for p in directory.parents if p.exists() and not p.is_dir())
        raise NotADirectoryError(f"{directory}: {blocking} is a file, not a directory; choose another output "
                                 "directory (or move the file away)") from None
    except PermissionError as exc:
        raise PermissionError(f"{directory}: cannot create it ({exc.strerror}); choose an output directory "
                              "you can write") from None
    return True


class OutputLock:
    """The lock of one output directory (created if missing); a context manager.

    Released, the lock file is deleted (before it is unlocked: a process that opened it meanwhile
    finds that the name no longer leads to the file it locked, and tries again), and so is the
    directory if this lock made it and nothing else was written there: a command that failed before
    it wrote anything leaves nothing behind."""

    ATTEMPTS = 10  # a lock released (its file deleted) between our open and our flock: try again

    def __init__(self, directory: str | os.PathLike, command: str):
        self.directory = Path(directory)
        self.command = command
        self._fd: int | None = None
        self._made = False

    def acquire(self) -> "OutputLock":
        """Take the lock, or raise OutputLockedError naming the directory and the holder's PID."""
        path = self.directory / LOCK_FILE
        for _ in range(self.ATTEMPTS):
            self._made = make_output_directory(self.directory) or self._made
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
            except FileNotFoundError:
                continue  # the directory was removed by a holder releasing it
            except PermissionError as exc:
                raise PermissionError(f"{path}: cannot open it ({exc.strerror}); choose an output directory "
                                      "you can write") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise OutputLockedError(
                    f"{self.directory} is in use by another {holder}; wait for it to finish, or use another "
                    "output directory") from None
            except BaseException:
                os.close(fd)
                raise
            if _same_file(fd, path):
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                          "command": self.command}).encode(), 0)
                self._fd = fd
                return self
            os.close(fd)  # we locked a file its holder had just deleted: not the lock any more
        raise OutputLockedError(f"{self.directory}: its lock keeps changing hands; try again")

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            os.unlink(self.directory / LOCK_FILE)
        except FileNotFoundError:
            pass  # removed by hand: the lock is released all the same
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None
        if self._made:
            with contextlib.suppress(OSError):  # not empty: the command wrote there, it stays
                self.directory.rmdir()

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _same_file(fd: int, path: Path) -> bool:
    try:
        return os.path.samestat(os.fstat(fd), os.stat(path))
    except FileNotFoundError:
        return False


def _holder(fd: int) -> str:
    """How a refusal names the holder, e.g. `farm generate` (PID 123 on host), from its lock file."""
    try:
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        who = f"`{info['command']}` (PID {info['pid']} on {info['host']})"
    except (ValueError, KeyError, TypeError):
        who = "process (its PID is not written yet)"
    return who


@contextlib.contextmanager
def lock_outputs(directories: Iterable[str | os.PathLike], command: str) -> Iterator[list[OutputLock]]:
    """Hold the locks of all `directories` (each taken before any is written; all or none)."""
    with contextlib.ExitStack() as stack:
        unique: dict[Path, Path] = {}
        for d in directories:
            unique.setdefault(Path(d).resolve(), Path(d))  # one lock per directory, however it is spelled
        yield [stack.enter_context(OutputLock(d, command)) for d in unique.values()]
