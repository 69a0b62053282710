"""Formatting of the report's figures and failure lists: numbers with units, spreads, frame lists, reasons grouped."""
from __future__ import annotations

import csv
import json
import math
import os
import re
from pathlib import Path

import numpy as np


# ---- small helpers --------------------------------------------------------------------------
def fmt(value, digits: int = 3, unit: str = "") -> str:
    """A number for a table: fixed digits for ordinary sizes, exponent for tiny/huge ones;
    None/NaN as an em dash."""
    if value is None or isinstance(value, str):
        return "—" if value in (None, "") else value
    if isinstance(value, bool):
        return "yes" if value else "no"
    try:
        v = float(value)
    except (TypeError, ValueError):
        return str(value)
    if not math.isfinite(v):
        return "—"
    if isinstance(value, (int, np.integer)):
        text = f"{int(value):d}"
    elif v != 0 and (abs(v) < 10 ** -digits or abs(v) >= 1e7):
        text = f"{v:.{max(digits - 1, 1)}e}"
    else:
        text = f"{v:.{digits}f}"
    return f"{text} {unit}".rstrip()


def read_json(path: Path):
    return json.loads(Path(path).read_text())


def csv_rows(path: Path) -> list[dict]:
    with open(path, newline="", encoding="utf-8", errors="replace") as f:
        return list(csv.DictReader(f))


def flatten_items(d, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    """Key/value rows of a (nested) dict for a table; lists shortened."""
    rows = []
    if not isinstance(d, dict):
        return [(prefix or "value", short_text(d))]
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and depth < 2:
            rows += flatten_items(v, key, depth + 1)
        else:
            rows.append((key, short_text(v)))
    return rows


def short_text(v) -> str:
    if isinstance(v, float):
        return fmt(v, 4)
    if isinstance(v, (list, tuple)):
        items = [short_text(x) for x in v[:8]]
        return "[" + ", ".join(items) + (f", … ({len(v)} items)" if len(v) > 8 else "") + "]"
    if isinstance(v, dict):
        return json.dumps(v, default=str)[:300]
    return fmt(v) if isinstance(v, (int, np.integer)) else str(v)


def relative_to(path, root: Path) -> str:
    """A path relative to the take folder when inside it, else as given."""
    try:
        rel = os.path.relpath(Path(path), Path(root))
    except ValueError:          # another drive
        return str(path)
    return str(path) if rel.startswith("..") else Path(rel).as_posix()


def build_section(title: str, anchor: str, build, *args) -> dict:
    """Run a section builder; an unexpected failure becomes the section's error text."""
    try:
        sec = build(*args)
    except Exception as e:  # the report must come out whatever a file holds
        sec = {"status": "error", "error": f"{type(e).__name__}: {e}"}
    sec.setdefault("status", "ok")
    sec.update(title=title, anchor=anchor)
    return sec


def as_array(values) -> np.ndarray:
    v = np.asarray(values, float)
    return v[np.isfinite(v)]


def median_or_none(v) -> float | None:
    v = as_array(v)
    return float(np.median(v)) if len(v) else None


def spread_text(values, digits: int, unit: str = "") -> str:
    """'median unit (min – max)' of the finite values; an em dash when there are none."""
    v = as_array(values)
    if not len(v):
        return "—"
    text = fmt(float(np.median(v)), digits)
    if len(v) > 1 and v.min() != v.max():
        text += f" ({fmt(float(v.min()), digits)} – {fmt(float(v.max()), digits)})"
    return f"{text} {unit}".rstrip()


def frames_text(frames, limit: int = 12) -> str:
    """Frame numbers as ranges: [3, 4, 5, 9] -> '3–5, 9'; long lists end in '… (N in all)'."""
    fs = sorted({int(f) for f in frames})
    runs = []
    for f in fs:
        if runs and f == runs[-1][1] + 1:
            runs[-1][1] = f
        else:
            runs.append([f, f])
    parts = [str(a) if a == b else f"{a}, {b}" if b == a + 1 else f"{a}–{b}" for a, b in runs]
    if len(parts) > limit:
        return ", ".join(parts[:limit]) + f", … ({len(fs)} in all)"
    return ", ".join(parts)


def reason_key(reason: str) -> str:
    """The kind of a failure, without the frame numbers and details that differ frame to
    frame: 'too few canopy points (frame 30: 0 ...)' -> 'too few canopy points';
    'cam1 has no image in frame set 38: dropped' -> 'cam1 has no image'."""
    key = re.sub(r"\s*\([^)]*\)", "", str(reason))
    key = re.sub(r"\s*\b(?:in|of|at|for)?\s*frame(?: set)?s? \d+\b", "", key)
    key = key.split(":")[0].strip(" ;,.")
    return key or str(reason).strip() or "no reason given"


def failure_rows(by_frame: dict, method: str = "") -> list[dict]:
    """Failures (frame -> reason) grouped by kind: [{method, reason, n, frames, example}],
    most frequent first."""
    groups: dict[str, list] = {}
    for f, reason in by_frame.items():
        groups.setdefault(reason_key(reason), []).append((int(f), str(reason)))
    out = []
    for key, items in groups.items():
        items.sort()
        examples = {r for _, r in items}
        out.append({"method": method, "reason": key, "n": len(items), "frames": frames_text(f for f, _ in items),
                    "example": "" if examples == {key} else items[0][1][:160]})
    return sorted(out, key=lambda g: (-g["n"], g["reason"]))


def failure_counts_text(failures: list[dict]) -> str:
    n = sum(g["n"] for g in failures)
    if not n:
        return "0"
    if len(failures) == 1:
        return f"{n} ({failures[0]['reason']})"
    return f"{n} (" + "; ".join(f"{g['reason']}: {g['n']}" for g in failures) + ")"


def csv_failures(t, value_cols: list[str], status_col: str | None = "status", why: str = "no value") -> dict:
    """frame -> reason for the rows of t without a value in value_cols (or with a status other
    than ok)."""
    out = {}
    frames = t.num("frame")
    status = t.text(status_col) if status_col and t.has(status_col) else [""] * len(t)
    has = np.zeros(len(t), bool)
    for c in value_cols:
        has |= np.isfinite(t.num(c))
    for f, s, ok in zip(frames, status, has):
        if not np.isfinite(f):
            continue
        if s not in ("", "ok"):
            out[int(f)] = s
        elif not ok:
            out[int(f)] = why
    return out


def info_failures(info: dict | None) -> dict | None:
    failed = (info or {}).get("failed")
    if isinstance(failed, dict):
        out = {}
        for k, v in failed.items():
            try:
                out[int(k)] = str(v)
            except (TypeError, ValueError):
                continue
        return out
    return None


def summary_stat(info: dict, key: str, digits: int, unit: str = "") -> str | None:
    s = info.get(key)
    if not isinstance(s, dict) or not s.get("n") or s.get("median") is None:
        return None
    text = fmt(s["median"], digits)
    if s.get("min") is not None and s.get("max") is not None and s["min"] != s["max"]:
        text += f" ({fmt(s['min'], digits)} – {fmt(s['max'], digits)})"
    return f"{text} {unit}".rstrip()


def percent_stats(errors, within: float) -> dict:
    """Summary of per-frame errors in per cent, as core/synth/products_truth.py gives it."""
    e = as_array(errors)
    if not len(e):
        return {"n": 0}
    return {"n": int(len(e)), "mean_percent": float(e.mean()), "std_percent": float(e.std()),
            "max_abs_percent": float(np.abs(e).max()),
            f"within_{within:g}_percent": float((np.abs(e) <= within).mean())}


def finite_or_none(x) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def target_verdict(n, max_abs, share_within, limit: float) -> str:
    """'pass' when every compared frame is within the limit, 'fail' when one is not, 'n/a'
    when nothing was compared. Judged on the largest |error| (the target holds in every
    frame), else on the share of frames within the limit."""
    if not n:
        return "n/a"
    m = finite_or_none(max_abs)
    if m is not None:
        return "pass" if m <= limit * (1 + 1e-9) else "fail"
    share = finite_or_none(share_within)
    if share is not None:
        return "pass" if share >= 1.0 - 1e-12 else "fail"
    return "n/a"


def percent_text(x, digits: int = 2, sign: bool = False) -> str:
    v = finite_or_none(x)
    if v is None:
        return "—"
    return f"{v:+.{digits}f} %" if sign else f"{v:.{digits}f} %"


def with_unit(x, unit: str, sign: bool = False, digits: int = 3) -> str:
    v = finite_or_none(x)
    if v is None:
        return "—"
    return (f"{v:+.{digits}f}" if sign else f"{v:.{digits}f}") + unit


def share_text(x) -> str:
    v = finite_or_none(x)
    return "—" if v is None else f"{100 * v:.0f} %"
