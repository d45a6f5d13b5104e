"""Where a store is, and the one-writer lock on it.

A store is known by its resolved path (:func:`resolve_store`: symlinks followed, ``..``
removed), so two spellings of one store (``alias.zarr -> real/t.zarr``) share one lock, one
set of temporary names and one overwrite. The lock is an exclusive ``flock`` on the file
``.<name>.lock`` beside the resolved store, holding the writer's pid. It is unlinked while
still held when the run ends, so nothing is left beside the store; a run killed with SIGKILL
leaves the file, but the kernel has released its lock and the next run takes it (and unlinks
it). A run that opened the file just before its holder unlinked it could lock a file that no
longer has a name: after taking the lock it checks that the path still names the locked inode,
and otherwise starts again.
"""

from __future__ import annotations

import fcntl
import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from pipeline.study.errors import StoreError

#: suffixes of the names a run makes beside a store (the longest sets the name limit)
LOCK_SUFFIX = ".lock"
NEW_SUFFIX = ".new~"  # a complete new store, waiting to be swapped in (overwrite)
OLD_SUFFIX = ".old~"  # the replaced store, being deleted (overwrite)
TMP_SUFFIX = ".tmp~"  # + pid: a store being built
_LONGEST_EXTRA = 1 + len(TMP_SUFFIX) + 7  # ".", the suffix and a pid of up to 7 digits
_BUSY_RETRY = 0.5  # s: a shared lock of 'pipeline info' lasts microseconds; wait that out


def sibling(store: Path, suffix: str) -> Path:
    """The hidden name ``.<store name><suffix>`` beside a (resolved) store.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store path.
    suffix : str
        One of the suffixes above.

    Returns
    -------
    pathlib.Path
        The sibling path.
    """
    return store.with_name(f".{store.name}{suffix}")


def _name_max(directory: Path) -> int:
    while not directory.exists() and directory != directory.parent:
        directory = directory.parent
    try:
        return int(os.pathconf(directory, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def enclosing_store(path: Path) -> Path | None:
    """The nearest parent directory of ``path`` that is a Zarr store (has a zarr.json).

    Parameters
    ----------
    path : pathlib.Path
        A resolved path.

    Returns
    -------
    pathlib.Path or None
        That directory, or None.
    """
    for parent in path.parents:
        if (parent / "zarr.json").is_file():
            return parent
    return None


def resolve_store(path: str | Path) -> Path:
    """The store's resolved path; StoreError for a path no store can have.

    Refused: the empty path, the file system root, a name too long for the names a run makes
    beside the store, and any path inside another Zarr store (overwriting or deleting the outer
    store would destroy it).

    Parameters
    ----------
    path : str or pathlib.Path
        The path as given (``--store``).

    Returns
    -------
    pathlib.Path
        The absolute path with every symlink followed.

    Raises
    ------
    StoreError
        For the paths above.
    """
    text = os.fspath(path)
    if not text.strip():
        raise StoreError("--store: the path is empty; give a directory path (it is created "
                         "if missing)")
    try:
        real = Path(os.path.realpath(text))
    except (OSError, ValueError) as exc:
        raise StoreError(f"{text}: cannot resolve the path ({exc})") from None
    if real.parent == real:
        raise StoreError(f"{text}: the file system root cannot be a store; give a directory "
                         "path below it")
    limit = _name_max(real.parent) - _LONGEST_EXTRA
    size = len(os.fsencode(real.name))
    if size > limit:
        raise StoreError(f"{text}: the store's name is {size} bytes long, at most {limit} are "
                         "allowed (a run keeps hidden files named after it beside the store); "
                         "give a shorter name")
    outer = enclosing_store(real)
    if outer is not None:
        raise StoreError(f"{text}: is inside the Zarr store {outer}; give a path outside any "
                         "store (replacing or deleting that store would destroy this one)")
    return real


def lock_file(store: Path) -> Path:
    """The lock file of a resolved store.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store path.

    Returns
    -------
    pathlib.Path
        The hidden ``.<store name>.lock`` beside it (:func:`sibling`).
    """
    return sibling(store, LOCK_SUFFIX)


def _holder(fd: int) -> str:
    return os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"


@contextmanager
def store_lock(store: Path) -> Iterator[None]:
    """Hold the exclusive lock of a resolved store; StoreError if another run holds it.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store (:func:`resolve_store`); its parent directory must exist.

    Yields
    ------
    None
        While the lock is held; the lock file (with this process's pid) is removed on exit.

    Raises
    ------
    StoreError
        Another 'pipeline run' writes the store.
    """
    path = lock_file(store)
    deadline = time.monotonic() + _BUSY_RETRY
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise StoreError(f"{store}: cannot create its lock file {path.name} "
                             f"({exc.strerror}); give --store a writable place") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = _holder(fd)
            os.close(fd)
            if time.monotonic() < deadline:
                time.sleep(0.02)  # perhaps only a reader's brief shared lock (pipeline info)
                continue
            raise StoreError(f"{store}: another 'pipeline run' (pid {other}) is writing this "
                             "store; wait for it to finish or give another --store") from None
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # locked a file its holder had just unlinked: start again
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        try:
            os.unlink(path)  # still holding the lock: a waiting run retries on the new file
        except OSError:
            pass
        os.close(fd)


def lock_holder(store: str | Path) -> str | None:
    """The pid of the 'pipeline run' writing the store now, or None.

    Parameters
    ----------
    store : str or pathlib.Path
        The store, as given (resolved here).

    Returns
    -------
    str or None
        The pid (``"?"`` if unreadable), or None when no run holds the lock.
    """
    path = lock_file(Path(os.path.realpath(os.fspath(store))))
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _holder(fd)
    finally:
        os.close(fd)
    return None


__all__ = ["LOCK_SUFFIX", "NEW_SUFFIX", "OLD_SUFFIX", "TMP_SUFFIX", "enclosing_store",
           "lock_file", "lock_holder", "resolve_store", "sibling", "store_lock"]
