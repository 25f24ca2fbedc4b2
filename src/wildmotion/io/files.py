"""Writing files so that a failure never leaves a half-written output."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from wildmotion.errors import OutputError


def atomic_write(path: Path, write: Callable[[Path], Any]) -> None:
    """Call ``write(tmp)`` on a temporary file beside ``path``, then move it into place.

    The temporary name keeps the suffix of ``path`` (writers such as matplotlib's and
    OpenCV's choose the format by it). On any failure the temporary file is removed and an
    existing ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{uuid.uuid4().hex}.tmp{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _existing_ancestor(path: Path) -> Path:
    """The nearest folder (or file) above ``path`` that exists."""
    for parent in path.parents:
        if parent.exists():
            return parent
    return Path.cwd()


def check_output_file(path: Path, overwrite: bool = False) -> None:
    """Check, before any work, that a result can be written to file ``path``.

    Its folder must be a folder that exists or can be made, and writable (tried by writing a
    file there); ``path`` must not be a folder, nor, unless ``overwrite``, an existing file.

    Raises
    ------
    OutputError
        Naming the path and what is wrong with it.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder; expected the path of a file to write")
    if path.exists() and not overwrite:
        raise OutputError(
            f"{path}: already exists; pass --overwrite (overwrite=True) to replace it"
        )
    _check_writable_folder(path.parent)


def check_output_folder(folder: Path) -> None:
    """Check, before any work, that ``folder`` is (or can be made) a writable folder.

    Raises
    ------
    OutputError
        Naming the path and what is wrong with it.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{folder}: is a file; expected a folder for the results")
    _check_writable_folder(folder)


def _check_writable_folder(folder: Path) -> None:
    base = folder if folder.exists() else _existing_ancestor(folder)
    if not base.is_dir():
        raise OutputError(f"{folder}: {base} is a file, so no folder can be made there")
    probe = base / f".wildmotion-write-test-{uuid.uuid4().hex}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise OutputError(f"{folder}: cannot write into {base} ({err.strerror})") from None


def _lock_holder(lock: Path) -> int | None:
    """The process id written in ``lock`` if that process is alive, else None."""
    try:
        pid = int(lock.read_text().strip() or "0")
    except (OSError, ValueError):
        return None
    if pid <= 0:
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        return pid
    return pid


@contextmanager
def output_lock(path: Path) -> Iterator[Path]:
    """Hold the lock of output ``path`` (a file ``.<name>.lock`` beside it) within the block.

    Two runs writing the same output cannot both go on: the second gets an
    :class:`OutputError` naming the process that holds the lock. A lock left by a process
    that no longer runs (killed) is taken over. Folders made for ``path`` are removed again
    if the block ends without ``path`` written.
    """
    path = Path(path)
    made = [p for p in (path.parent, *path.parent.parents) if not p.exists()]
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.parent / f".{path.name}.lock"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            holder = _lock_holder(lock)
            if holder is not None and holder != os.getpid():
                raise OutputError(
                    f"{path}: another wildmotion run (process {holder}) is writing it; wait for "
                    f"it, or remove {lock} if that process is not wildmotion"
                ) from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(str(os.getpid()))
        break
    else:  # pragma: no cover (another process took the stale lock in between)
        raise OutputError(f"{path}: could not take its lock {lock}")
    try:
        yield lock
    finally:
        lock.unlink(missing_ok=True)
        if not path.exists():  # nothing was written: take away the folders made for it
            for folder in made:
                try:
                    folder.rmdir()
                except OSError:
                    break
