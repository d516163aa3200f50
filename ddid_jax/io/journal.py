"""Checkpoints of a long command, so that an interrupted run (Ctrl-C, ``kill -9``, a power cut)
loses at most the unit of work in progress and ``--resume`` continues from there.

A command that writes its target once at the end (``ddid import`` and ``ddid preprocess``
replace the database atomically, :func:`ddid_jax.io.database.atomic_write`) keeps each finished
unit (a trial, a subject) in a folder beside the target::

    .db.h5.import.journal/
        key.json          what the work is: the command, its inputs and options, the package version
        3f2a....pkl       one finished unit, written whole (temporary file, fsync, rename)
        ...

The target itself is untouched until the command finishes, so after an interruption it is
exactly as it was before; the journal is removed once the target is written. ``--resume``
reloads the units of a journal whose key matches the new run's (same inputs, options and
package version); any other journal is discarded and the work starts over. A unit that is
unreadable (a disk that filled up, a file from elsewhere) is dropped and redone, never trusted.

Units are pickles: they hold this package's own records (numpy arrays, dataclasses) and are read
only by the same version of it that wrote them, from the folder of the user's own target.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path
from typing import Any

from ddid_jax.errors import InputError
from ddid_jax.io.database import write_bytes_atomic


class Journal:
    """The checkpoints of one command's work on ``target``.

    Args:
        target: the file the command writes at the end (a database).
        command: the command's name (``import``, ``preprocess``), part of the folder's name.
        key: what identifies the work (inputs, options); JSON-serialisable. A journal whose key
            differs is never resumed.
        resume: reload a matching journal's units; otherwise any journal there is discarded.

    Attributes:
        resumed: how many units were reloaded from an interrupted run.
    """

    def __init__(self, target: str | os.PathLike, command: str, key: dict[str, Any], *, resume: bool):
        import ddid_jax

        self.target = Path(target)
        self.folder = self.target.parent / f".{self.target.name}.{command}.journal"
        self.key = {"command": command, "version": ddid_jax.__version__, **key}
        self._units: dict[str, Any] = {}
        self.stale = False  # a journal of other work (or of a run without --resume) was discarded
        if self.folder.is_dir():
            if resume and self._stored_key() == json.loads(json.dumps(self.key, default=str)):
                self._load()
            else:
                self.stale = True
                shutil.rmtree(self.folder, ignore_errors=True)
        self.resumed = len(self._units)

    def _stored_key(self) -> dict | None:
        try:
            return json.loads((self.folder / "key.json").read_text())
        except (OSError, ValueError):
            return None

    def _load(self) -> None:
        for p in sorted(self.folder.glob("*.pkl")):
            try:
                with open(p, "rb") as fh:
                    name, value = pickle.load(fh)
            except Exception:  # noqa: BLE001 - an unreadable unit is redone, whatever broke it
                p.unlink(missing_ok=True)
                continue
            self._units[name] = value

    def __contains__(self, name: str) -> bool:
        return name in self._units

    def get(self, name: str) -> Any:
        """The unit ``name`` of the interrupted run (KeyError if it has none)."""
        return self._units[name]

    def save(self, name: str, value: Any) -> None:
        """Keeps a finished unit: written whole before this returns, or not at all."""
        if not self.folder.is_dir():
            try:
                self.folder.mkdir()
            except OSError as exc:
                raise InputError(f"cannot keep checkpoints beside the target ({exc.strerror or exc})",
                                 str(self.folder)) from None
            write_bytes_atomic(self.folder / "key.json", json.dumps(self.key, default=str).encode())
        self._units[name] = value
        data = pickle.dumps((name, value), protocol=pickle.HIGHEST_PROTOCOL)
        write_bytes_atomic(self.folder / f"{hashlib.sha1(name.encode()).hexdigest()[:16]}.pkl", data)

    def finish(self) -> None:
        """The target is written (or the work failed for good): the checkpoints go."""
        shutil.rmtree(self.folder, ignore_errors=True)

    @staticmethod
    def discard(target: str | os.PathLike, command: str) -> None:
        """Removes ``command``'s checkpoints beside ``target``: the work stopped on an error that
        a rerun would meet again (an interruption keeps them for ``--resume``)."""
        t = Path(target)
        shutil.rmtree(t.parent / f".{t.name}.{command}.journal", ignore_errors=True)


def file_identity(path: str | os.PathLike | None) -> list | None:
    """(resolved path, size, mtime in ns) of a file, for a journal's key: a resumed unit must
    come from the same input file."""
    if path is None:
        return None
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return [str(p), None, None]
    return [str(p.resolve()), st.st_size, st.st_mtime_ns]


__all__ = ["Journal", "file_identity"]
