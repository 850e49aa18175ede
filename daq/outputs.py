"""Output files that never destroy data: every command that writes a file goes through here.

* :func:`check_output` before any work (before arming a trigger, before a long simulation):
  the directory exists and is writable, the name is free (or ``--force``), and the output is
  not one of the command's inputs (same ``(st_dev, st_ino)``, so hard links count; refused
  even with ``--force``).
* :func:`open_exclusive` creates the file with ``O_EXCL`` and holds an exclusive ``flock`` on
  it while it is written, so of two writers racing for one name the second fails at once and
  the first's file stays valid. Recordings are written straight into the final name: a crash
  leaves the file where the user looks for it, ready for ``rigtwin recover``.
* :func:`claimed_output` does the same for writers that take a path (python-can log writers,
  Rerun, matplotlib, numpy): the name is claimed empty, the writer fills it, and a failure
  removes what was claimed.

Imports only the standard library and :mod:`daq.errors` (``rigtwin simulate`` uses it too).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import os
import stat
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from daq.errors import OutputError

__all__ = ["add_force_argument", "check_output", "claimed_output", "exclusive_output",
           "open_exclusive",
           "same_file"]

_FORCE_HINT = "--force replaces it"


def add_force_argument(p: argparse.ArgumentParser | argparse._ArgumentGroup,
                       what: str = "output files") -> None:
    """The ``--force`` option every writing command has, with one wording."""
    p.add_argument("--force", action="store_true",
                   help=f"replace existing {what} (never an input, never a file another "
                        "process is writing; default: refuse)")


def same_file(a: str | Path, b: str | Path) -> bool:
    """True when ``a`` and ``b`` both exist and are the same file (hard links included)."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return False
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def check_output(path: str | Path, *, force: bool = False,
                 inputs: Iterable[str | Path] = (), what: str = "output") -> Path:
    """Check that ``path`` can be created now; raise :class:`OutputError` naming it if not.

    ``what`` names the output in the message (e.g. ``"recording"``, ``"--rrd"``).
    """
    p = Path(path)
    for src in inputs:
        if same_file(p, src):
            raise OutputError(f"{p}: {what} is the input {src} (same file); refusing to write "
                              "over it, even with --force")
    try:
        st = os.lstat(p)
    except OSError:  # missing, or a path through a non-directory: judged by the directory
        st = None
    if st is not None:
        mode = _target_mode(p)
        if mode is not None and stat.S_ISDIR(mode):
            raise OutputError(f"{p}: {what} is a directory")
        if mode is not None and _is_stream(mode):
            return p  # /dev/null, /dev/stdout, a FIFO: written into, nothing replaced
        if mode is not None and not stat.S_ISREG(mode):
            raise OutputError(f"{p}: {what} exists and is not a regular file; refusing to "
                              "write to it")
        if not force:
            raise OutputError(f"{p}: {what} already exists ({st.st_size} bytes); "
                              f"{_FORCE_HINT}")
    _check_directory(p, what)
    return p


def _target_mode(p: Path) -> int | None:
    """The mode of what ``p`` points to (``None``: a dangling symlink)."""
    try:
        return os.stat(p).st_mode
    except OSError:
        return None


def _is_stream(mode: int) -> bool:
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _check_directory(p: Path, what: str) -> None:
    """The directory exists and a file can be created in it (tried, so root and read-only
    mounts are judged right, which ``os.access`` does not do)."""
    d = p.parent
    if not d.is_dir():
        raise OutputError(f"{p}: cannot create {what}: directory {d} does not exist")
    probe = d / f".{p.name}.rigtwin-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return  # a probe of ours left by a crash: the directory is writable
    except OSError as exc:
        raise OutputError(f"{p}: cannot create {what} in {d}: {exc.strerror}") from exc
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def _lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    return True


def open_exclusive(path: str | Path, *, force: bool = False,
                   what: str = "output") -> IO[bytes]:
    """Create ``path`` (``O_EXCL``) and return it open for binary writing, exclusively locked.

    With ``force`` an existing file is replaced (unlinked first, so a reader holding it keeps
    the old content), unless another process holds its lock: a file being written is never
    replaced. The lock is released when the file is closed.
    """
    p = Path(path)
    mode = _target_mode(p)
    if mode is not None and _is_stream(mode):
        try:
            return open(p, "wb")  # a character device or FIFO: written into, no replacing
        except OSError as exc:
            raise OutputError(f"{p}: cannot open {what}: {exc.strerror}") from exc
    for _attempt in range(3):
        try:
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, 0o644)
        except FileExistsError:
            if not force:
                raise OutputError(f"{p}: {what} already exists (another writer may have "
                                  f"just created it); {_FORCE_HINT}") from None
            _remove_unlocked(p, what)
            continue
        except OSError as exc:
            raise OutputError(f"{p}: cannot create {what}: {exc.strerror}") from exc
        if not _lock(fd):  # pragma: no cover - a racer locked our brand-new file
            os.close(fd)
            raise OutputError(f"{p}: {what} is being written by another process")
        return os.fdopen(fd, "wb")
    raise OutputError(f"{p}: {what} keeps being re-created by another process")


def _remove_unlocked(p: Path, what: str) -> None:
    try:
        fd = os.open(p, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"{p}: cannot replace {what}: {exc.strerror}") from exc
    try:
        if not _lock(fd):
            raise OutputError(f"{p}: {what} is being written by another process; not "
                              "replacing it even with --force")
        os.unlink(p)
    except FileNotFoundError:
        pass
    except OSError as exc:
        raise OutputError(f"{p}: cannot replace {what}: {exc.strerror}") from exc
    finally:
        os.close(fd)


def _remove_if_same(p: Path, st: os.stat_result) -> None:
    """Unlink ``p`` if it is still the regular file ``st`` (never a device, FIFO, newer file)."""
    with contextlib.suppress(OSError):
        now = os.stat(p)
        if stat.S_ISREG(now.st_mode) and (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino):
            os.unlink(p)


@contextlib.contextmanager
def exclusive_output(path: str | Path, *, force: bool = False, what: str = "output",
                     remove_on: type[BaseException] | tuple[type[BaseException], ...]
                     = BaseException) -> Iterator[IO[bytes]]:
    """:func:`open_exclusive`, held open and locked while the caller writes; closed after.

    On an exception of ``remove_on`` the file is removed, if it is still the regular file
    created here.
    """
    fh = open_exclusive(path, force=force, what=what)
    st = os.fstat(fh.fileno())
    try:
        with fh:
            yield fh
    except remove_on:
        _remove_if_same(Path(path), st)
        raise


@contextlib.contextmanager
def claimed_output(path: str | Path, *, force: bool = False,
                   inputs: Iterable[str | Path] = (), what: str = "output") -> Iterator[Path]:
    """Check and claim ``path`` (an empty file), yield it for a path-taking writer to fill.

    On an exception the claimed file is removed, if it is still the one claimed.
    """
    p = check_output(path, force=force, inputs=inputs, what=what)
    with open_exclusive(p, force=force, what=what) as fh:
        st = os.fstat(fh.fileno())
    try:
        yield p
    except BaseException:
        _remove_if_same(p, st)
        raise
