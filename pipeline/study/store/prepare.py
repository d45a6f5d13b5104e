"""The store a run writes: created, replaced (``--overwrite``) or reopened to resume.

Everything that could corrupt a store is refused here, before the first write: a path that is
not a pipeline store, a store holding another store, a store of another study or block size,
damage that cannot be recomputed, too little free disk, a read-only directory.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from pipeline.study.definition.resolve import ResolvedStudy
from pipeline.study.errors import StoreError
from pipeline.study.store.layout import LEDGER, Layout, estimate_bytes, write_template
from pipeline.study.store.reader import check_integrity, check_resumable, read_state
from pipeline.study.store.replace import check_space, create_store, replace_store, tree_bytes
from pipeline.study.store.writer import StoreWriter

__all__ = ["check_writable", "prepare_store"]


def _is_pipeline_store(path: Path) -> bool:
    """Whether ``path`` is something 'pipeline run' wrote, even damaged: root attrs with a
    study hash, or a ledger."""
    try:
        attrs = json.loads((path / "zarr.json").read_text()).get("attributes", {})
        if "schema_version" in attrs and "study_hash" in attrs:
            return True
    except (OSError, ValueError, AttributeError):
        pass
    return any((path / LEDGER / name / "zarr.json").is_file()
               for name in ("point_writes", "block_writes"))


def _nested_stores(path: Path) -> list[Path]:
    """Zarr groups below the store other than its root and ledger (a store inside it)."""
    found = []
    for dirpath, dirs, files in os.walk(path):
        here = Path(dirpath)
        if here in (path, path / LEDGER):
            continue
        if "zarr.json" in files:
            try:
                kind = json.loads((here / "zarr.json").read_text()).get("node_type")
            except (OSError, ValueError, AttributeError):
                kind = None
            if kind != "array":
                found.append(here)
                dirs.clear()
    return found


def _check_replaceable(path: Path) -> None:
    if not _is_pipeline_store(path):
        raise StoreError(f"{path}: exists and is not a pipeline store; refusing to overwrite "
                         "it")
    nested = _nested_stores(path)
    if nested:
        raise StoreError(f"{path}: holds another store ({nested[0]}) that 'pipeline run' did "
                         "not write; move it out before overwriting")


def prepare_store(rs: ResolvedStudy, path: Path, *, overwrite: bool, measures: bool
                  ) -> StoreWriter:
    """Create, replace or reopen the store; refuse anything that would corrupt one.

    Runs under the store's lock, with ``path`` resolved (:func:`run_study` does both).

    Parameters
    ----------
    rs : ResolvedStudy
        The study.
    path : pathlib.Path
        The resolved store.
    overwrite : bool
        Replace an existing pipeline store.
    measures : bool
        Whether the localization measures are computed.

    Returns
    -------
    StoreWriter
        The writer, its ledger counts without the damaged blocks (which are recomputed).
    """
    path = Path(path)
    check_writable(path)
    layout = Layout.of(rs, measures)

    def write(directory: Path) -> None:
        write_template(directory, layout)

    needed = estimate_bytes(layout)
    empty_dir = path.is_dir() and not any(path.iterdir())
    if path.exists() and not empty_dir:
        if overwrite:
            _check_replaceable(path)
            check_space(path, needed, freed=tree_bytes(path))
            replace_store(path, write)
            return StoreWriter(path, rs, layout)
        state = read_state(path)
        check_resumable(state, rs, measures)
        damage = check_integrity(state, list(layout.specs), layout)
        if not damage.recomputable:
            raise StoreError(f"{path}: {damage.summary()}; recompute it with --overwrite")
        writer = StoreWriter(path, rs, layout, damage)
        todo = {g: int(np.count_nonzero(c == 0)) for g, c in writer.counts.items()}
        check_space(path, estimate_bytes(layout, todo))
        return writer
    check_space(path, needed)
    create_store(path, write)
    return StoreWriter(path, rs, layout)


def _writable(path: Path) -> bool:
    # root passes os.access whatever the mode bits: honour a store made read-only (chmod a-w)
    return os.access(path, os.W_OK) and bool(path.stat().st_mode & 0o222)


def check_writable(path: Path) -> None:
    """StoreError unless the store (or the directory it will be created in) is writable.

    Parameters
    ----------
    path : pathlib.Path
        The store directory; it need not exist yet.

    Raises
    ------
    StoreError
        If ``path`` is a file; if it does not exist and its nearest existing ancestor is not a
        writable directory; or if the store or one of its immediate subdirectories is
        read-only.
    """
    if path.exists() and not path.is_dir():
        raise StoreError(f"{path}: exists and is a file, not a store directory; give --store a "
                         "directory path (it is created if missing)")
    if not path.exists():
        parent = path.parent
        while not parent.exists() and parent != parent.parent:
            parent = parent.parent
        if not (parent.is_dir() and _writable(parent)):
            raise StoreError(f"{path}: cannot create the store, {parent} is not a writable "
                             "directory")
        return
    dirs = [path] + [d for d in path.iterdir() if d.is_dir()]
    locked = [d for d in dirs if not _writable(d)]
    if locked:
        raise StoreError(f"{path}: store is read-only (no write permission on {locked[0]}); "
                         f"make it writable (chmod -R u+w {path}) or give another --store")
