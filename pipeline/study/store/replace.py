"""Creating and replacing a store's directory so that its path always names a whole store.

Every name a run makes lives beside the resolved store (:mod:`pipeline.study.store.lock`), and
everything here runs under the store's lock:

- **create**: the template is written into ``.<name>.tmp~<pid>`` and renamed to the path;
  a failure (disk full, a kill) leaves at most the temporary directory, which this function
  (or the next run's :func:`recover`) deletes.
- **overwrite**: build the new store in a temporary directory and rename it to
  ``.<name>.new~`` (complete from then on); rename the old store aside to ``.<name>.old~``;
  rename the new one to the path; delete the old one. Killed at any moment, the path holds
  the old or the new store, or (between the two renames) nothing while both are whole beside
  it; the next run's :func:`recover` finishes the swap (or, if only the old one is whole, undoes
  it) and deletes what is left, so nothing stays beside the store.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from pipeline.study.errors import StoreError
from pipeline.study.faults import checkpoint
from pipeline.study.store.lock import NEW_SUFFIX, OLD_SUFFIX, TMP_SUFFIX, sibling


def format_bytes(n: float) -> str:
    """``n`` bytes in kB, MB, GB or TB (powers of 1000), three significant digits.

    Parameters
    ----------
    n : float
        A number of bytes (may be negative).

    Returns
    -------
    str
        E.g. ``"512 B"``, ``"1.5 MB"``; whole bytes below 1000, PB for anything larger.
    """
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError("unreachable")  # pragma: no cover


def free_bytes(path: Path) -> int:
    """Bytes free to this user on the file system that holds (or would hold) ``path``.

    Parameters
    ----------
    path : pathlib.Path
        A path that may not exist yet; its nearest existing ancestor is asked.

    Returns
    -------
    int
        ``f_bavail * f_frsize`` of that file system (blocks available to unprivileged users).
    """
    while not path.exists() and path != path.parent:
        path = path.parent
    st = os.statvfs(path)
    return int(st.f_bavail * st.f_frsize)


def check_space(store: Path, needed: int, *, freed: int = 0) -> None:
    """StoreError unless ``needed`` bytes (minus ``freed``, what the run deletes first) fit.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store.
    needed : int
        :func:`pipeline.study.store.layout.estimate_bytes` of what the run writes.
    freed : int
        Bytes of an old store the run deletes before it writes the blocks.

    Raises
    ------
    StoreError
        With the size needed and the space free.
    """
    free = free_bytes(store.parent)
    if needed > free + freed:
        also = f" (after deleting the old store's {format_bytes(freed)})" if freed else ""
        raise StoreError(f"{store}: the store needs up to {format_bytes(needed)} (uncompressed)"
                         f" and only {format_bytes(free + freed)} are free{also} on that file "
                         "system; free some space, give another --store or fewer realizations")


def tree_bytes(path: Path) -> int:
    """Bytes the files below ``path`` occupy on disk.

    Parameters
    ----------
    path : pathlib.Path
        A directory (not followed through symbolic links below it).

    Returns
    -------
    int
        The sum of the allocated blocks (``st_blocks * 512``) of the files below it; files that
        vanish or cannot be read while walking count 0.
    """
    total = 0
    for dirpath, _, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(dirpath, f)).st_blocks * 512
            except OSError:
                pass
    return total


def delete_tree(path: Path) -> None:
    """Delete a directory entry by entry (each a named fault point), then the directory.

    Parameters
    ----------
    path : pathlib.Path
        The directory to delete; a file or symbolic link is unlinked (nothing happens if it does
        not exist).
    """
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
        return
    for entry in sorted(path.iterdir()):
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
        checkpoint("overwrite:delete")
    path.rmdir()


def disk_full(exc: BaseException | None) -> bool:
    """Whether ``exc`` is the file system's "no space left" or "quota exceeded" error."""
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


def _build(store: Path, write: Callable[[Path], None]) -> Path:
    """Write a store into a fresh temporary directory beside ``store``; delete it on failure."""
    tmp = sibling(store, f"{TMP_SUFFIX}{os.getpid()}")
    if tmp.exists():
        delete_tree(tmp)
    try:
        tmp.mkdir()
        write(tmp)
        _fsync_dir(tmp)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if disk_full(exc):
            raise StoreError(f"{store}: no space left on the device while creating the store; "
                             "nothing was written, free some space and run again") from None
        raise
    return tmp


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def create_store(store: Path, write: Callable[[Path], None]) -> None:
    """Create a store at a path that holds none (absent, or an empty directory).

    Parameters
    ----------
    store : pathlib.Path
        The resolved store.
    write : callable
        Writes the template into the directory it is given.
    """
    tmp = _build(store, write)
    os.replace(tmp, store)  # over an empty directory too
    _fsync_dir(store.parent)


def replace_store(store: Path, write: Callable[[Path], None]) -> None:
    """Replace the store at ``store`` by a new one: build, rename aside, swap, delete.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store (the caller has checked that it is a pipeline store).
    write : callable
        Writes the new template into the directory it is given.
    """
    new, old = sibling(store, NEW_SUFFIX), sibling(store, OLD_SUFFIX)
    tmp = _build(store, write)
    os.rename(tmp, new)
    _fsync_dir(store.parent)
    checkpoint("overwrite:built")
    os.rename(store, old)
    checkpoint("overwrite:aside")
    os.rename(new, store)
    _fsync_dir(store.parent)
    checkpoint("overwrite:swapped")
    delete_tree(old)


def leftovers(store: Path) -> list[Path]:
    """What an interrupted creation or overwrite left beside the store.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store path.

    Returns
    -------
    list[pathlib.Path]
        The hidden siblings ``.<name>`` + ``NEW_SUFFIX`` / ``OLD_SUFFIX`` / ``TMP_SUFFIX``... that
        exist, sorted; empty if the store's parent directory does not exist.
    """
    if not store.parent.is_dir():
        return []
    prefix = f".{store.name}"
    names = {f"{prefix}{NEW_SUFFIX}", f"{prefix}{OLD_SUFFIX}"}
    return sorted(p for p in store.parent.iterdir()
                  if p.name in names or p.name.startswith(f"{prefix}{TMP_SUFFIX}"))


def pending_swap(store: Path) -> Path | None:
    """The complete store an interrupted overwrite left beside a path that holds none.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store path.

    Returns
    -------
    pathlib.Path or None
        The new (checked first) or old sibling that holds a ``zarr.json``; None if ``store``
        exists (or is a symbolic link) or neither sibling is a store.
    """
    if store.exists() or store.is_symlink():
        return None
    for suffix in (NEW_SUFFIX, OLD_SUFFIX):
        aside = sibling(store, suffix)
        if (aside / "zarr.json").is_file():
            return aside
    return None


def recover(store: Path) -> list[str]:
    """Finish (or undo) an interrupted overwrite and delete what it left; under the lock.

    Parameters
    ----------
    store : pathlib.Path
        The resolved store.

    Returns
    -------
    list of str
        What was done (for the run's log), empty when there was nothing to recover.
    """
    done: list[str] = []
    aside = pending_swap(store)
    if aside is not None:
        os.rename(aside, store)
        _fsync_dir(store.parent)
        what = "finished" if aside.name.endswith(NEW_SUFFIX) else "undid"
        done.append(f"{what} an interrupted --overwrite ({aside.name})")
    for path in leftovers(store):
        delete_tree(path)
        done.append(f"deleted {path.name}")
    return done


__all__ = ["check_space", "create_store", "delete_tree", "disk_full", "format_bytes",
           "free_bytes", "leftovers", "pending_swap", "recover", "replace_store", "tree_bytes"]
