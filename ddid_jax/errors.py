"""Errors raised for a user's mistakes: one clear sentence, never a JAX trace."""

from __future__ import annotations


class DDIDError(Exception):
    """Base class of every error that ddid_jax raises on purpose."""


class InputError(DDIDError, ValueError):
    """Bad input data: a file, a column, a unit, a frame.

    The message names the file (when there is one) and what is wrong, in one line.
    """

    def __init__(self, message: str, path: str | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{self.path}: {message}" if self.path else message)


class ModelError(InputError):
    """A body model that cannot be imported or built (unsupported joint, bad inertia, ...)."""
