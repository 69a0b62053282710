"""Parsing of the command line's values: NAME=VALUE pairs, comma-separated numbers."""
from __future__ import annotations

from ..core.errors import InputError


def pairs(values: list[str] | None, option: str, convert=str) -> dict:
    """NAME=VALUE arguments -> {NAME: VALUE}."""
    out = {}
    for item in values or []:
        name, sep, value = item.partition("=")
        if not sep or not name or not value:
            raise InputError(f"{option} {item!r} is not NAME=VALUE", fix=f"write e.g. {option} cam1=...")
        if name in out:
            raise InputError(f"{option} gives camera {name!r} twice")
        try:
            out[name] = convert(value)
        except ValueError:
            raise InputError(f"{option} {item!r}: {value!r} is not a number") from None
    return out


def point(text: str, option: str, n: int) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise InputError(f"{option} {text!r} is not {n} numbers separated by commas", fix=f"e.g. {option} " +
                         ",".join(["1.5"] * n))
    return values
