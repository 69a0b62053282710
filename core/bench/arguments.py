"""Command-line number types shared by the benchmarks: one parser per kind and range, with
the message argparse shows for a bad value."""
from __future__ import annotations

import argparse
import math


def number(kind=float, *, minimum=None, above=None, below=None):
    """An argparse `type`: text -> kind (int or float), finite, >= minimum, > above, < below."""
    what = "a whole number" if kind is int else "a number"

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not finite")
        if minimum is not None and v < minimum:
            raise argparse.ArgumentTypeError(f"{text!r}: give at least {minimum}")
        if above is not None and not v > above:
            raise argparse.ArgumentTypeError(f"{text!r}: give more than {above}")
        if below is not None and not v < below:
            raise argparse.ArgumentTypeError(f"{text!r}: give less than {below}")
        return v

    return parse


def point(n: int, *, keyword: str | None = None):
    """An argparse `type`: "X,Y,Z" -> n floats, or `keyword` itself where one is allowed."""

    def parse(text: str):
        if keyword is not None and text == keyword:
            return text
        try:
            values = [float(v) for v in text.split(",")]
        except ValueError:
            values = []
        if len(values) != n or not all(math.isfinite(v) for v in values):
            also = f" or {keyword!r}" if keyword else ""
            raise argparse.ArgumentTypeError(f"{text!r} is not {n} numbers separated by commas{also}")
        return values

    return parse


def sizes(text: str) -> list[tuple[int, int]]:
    """An argparse `type`: "1280x800,3840x2400" -> [(1280, 800), (3840, 2400)], each at least 32x20."""
    out = []
    for item in text.split(","):
        item = item.strip().lower()
        w, sep, h = item.partition("x")
        if not sep or not w.isdigit() or not h.isdigit() or int(w) < 32 or int(h) < 20:
            raise argparse.ArgumentTypeError(f"{item!r} is not WIDTHxHEIGHT (at least 32x20), e.g. 1280x800")
        out.append((int(w), int(h)))
    if not out:
        raise argparse.ArgumentTypeError("give at least one size, e.g. 1280x800")
    return out
