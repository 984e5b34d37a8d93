"""SQLite, with write transactions queued in-process before BEGIN IMMEDIATE.

SQLite allows one writer at a time. A transaction that finds the database
locked sleeps and polls (1, 2, 5, 10 ... 100 ms), so under load the threads
of one web process that wait longest sleep longest while newcomers get in
first: a long tail of slow requests. Here the threads of a process take a
lock before ``BEGIN IMMEDIATE``, handed over the moment the holder commits;
only the few processes compete through SQLite's own polling.
"""

from __future__ import annotations

import threading

from django.db.backends.sqlite3 import base

_locks: dict[str, threading.Lock] = {}
_locks_guard = threading.Lock()


def _lock_for(name: str) -> threading.Lock:
    with _locks_guard:
        return _locks.setdefault(str(name), threading.Lock())


class DatabaseWrapper(base.DatabaseWrapper):
    _held_write_lock: threading.Lock | None = None

    def _start_transaction_under_autocommit(self):
        lock = _lock_for(self.settings_dict["NAME"])
        lock.acquire()
        self._held_write_lock = lock
        try:
            super()._start_transaction_under_autocommit()
        except BaseException:
            self._release_write_lock()
            raise

    def set_autocommit(
        self, autocommit, force_begin_transaction_with_broken_autocommit=False
    ):
        try:
            return super().set_autocommit(
                autocommit,
                force_begin_transaction_with_broken_autocommit=(
                    force_begin_transaction_with_broken_autocommit
                ),
            )
        finally:
            if autocommit:
                self._release_write_lock()

    def close(self):
        try:
            super().close()
        finally:
            self._release_write_lock()

    def _release_write_lock(self) -> None:
        lock, self._held_write_lock = self._held_write_lock, None
        if lock is not None:
            lock.release()
