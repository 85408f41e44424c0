"""Sweeps that share one sqlite MLflow store, started at the same moment.

MLflow creates (or migrates) a sqlite store's schema the first time a process opens it. Two processes that open
a store that does not exist yet both create its tables, and the second one fails on ``table ... already exists``;
two that create the same experiment race likewise. :func:`store_lock` serialises that first contact: a driver
holds an exclusive ``flock`` on ``<store>.lock`` (beside the database file) while it opens the store, creates its
experiment and its parent run, then lets go; the trials' writes that follow need no lock (sqlite's own locking
serialises them). A tracking server does its own locking: a server URI takes no lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
from collections.abc import Iterator
from pathlib import Path

LOCK_SUFFIX = ".lock"


def sqlite_file(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI, else None."""
    return Path(uri[len("sqlite:///"):]) if uri.startswith("sqlite:///") else None


@contextlib.contextmanager
def store_lock(uri: str, verbose: bool = False) -> Iterator[None]:
    """Hold the store's lock (module docstring) and make sure its schema exists and is current before the block
    runs; a server URI, or a store in a directory that cannot be written, is not locked."""
    db = sqlite_file(uri)
    if db is None or not db.parent.is_dir():
        yield
        return
    try:
        fd = os.open(db.with_name(db.name + LOCK_SUFFIX), os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # a read-only directory: MLflow's own error, where the store is used, names it
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        _create_schema(uri, verbose)
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def _create_schema(uri: str, verbose: bool) -> None:
    """Open the store once, which creates or migrates its tables (MLflow's notes on it shown with ``verbose``)."""
    from mlflow.tracking import MlflowClient  # noqa: PLC0415 (MLflow, only where a store is opened)

    db_logger = logging.getLogger("mlflow.store.db.utils")
    level = db_logger.level
    if not verbose:
        db_logger.setLevel(logging.WARNING)
    try:
        MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
    finally:
        db_logger.setLevel(level)
