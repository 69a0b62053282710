"""Errors that reach the user: each names the file, camera and frame involved and what to do."""
from __future__ import annotations

from pathlib import Path


class ChuteScopeError(Exception):
    """An input or state problem the user can fix. The message is complete on its own."""

    def __init__(self, what: str, *, path: str | Path | None = None, camera: str | None = None,
                 frame: int | None = None, fix: str | None = None):
        self.what = what
        self.path = None if path is None else str(path)
        self.camera = camera
        self.frame = frame
        self.fix = fix
        super().__init__(self._message())

    def _message(self) -> str:
        where = []
        if self.path is not None:
            where.append(f"file {self.path}")
        if self.camera is not None:
            where.append(f"camera {self.camera!r}")
        if self.frame is not None:
            where.append(f"frame {self.frame}")
        text = (", ".join(where) + ": " if where else "") + self.what
        if self.fix:
            text += f" — {self.fix}"
        return text


class InputError(ChuteScopeError):
    """A file or argument the user supplied is missing, unreadable or inconsistent."""
