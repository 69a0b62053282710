"""Option sets of the jobs (dataclasses) built from a user's dict: unknown keys are refused with
the list of known ones, so a typo never silently falls back to a default."""
from __future__ import annotations

from dataclasses import fields

from .errors import InputError


def check_option_keys(cls, d: dict | None, what: str) -> dict:
    """A copy of d after checking that every key is a field of the dataclass cls."""
    d = dict(d or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(f"unknown {what} options: {', '.join(unknown)}", fix=f"use some of: {', '.join(sorted(known))}")
    return d


class JobOptions:
    """Base of a job's Config dataclass: from_dict(d) refuses unknown keys, naming the job's
    options as `what` says (a class attribute, not a field)."""
    what = "job"

    @classmethod
    def from_dict(cls, d: dict | None):
        return cls(**check_option_keys(cls, d, cls.what))
