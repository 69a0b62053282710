"""Writing a synthetic take's text files: truth tables and TOML documents."""
from __future__ import annotations

from pathlib import Path


def write_csv(path: Path, header: str, rows) -> None:
    """Rows of already formatted cells under a header line."""
    with open(path, "w", newline="") as fh:
        fh.write(header + "\n")
        for r in rows:
            fh.write(",".join(r) + "\n")


def write_toml(path: Path, data: dict) -> None:
    import tomli_w

    path.write_text(tomli_w.dumps(data), encoding="utf-8")
