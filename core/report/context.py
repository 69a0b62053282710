"""What every section of the report is built from: the take, its paths, the notes, image links."""
from __future__ import annotations

import os
import shlex
from pathlib import Path
from urllib.parse import quote

from ..footage.take_paths import TakePaths


REPORT_FILE = "report.html"


REPORT_FILES_DIR = "report_files"       # the report's own images, under TAKE/analysis/


NOT_RUN = "not run"


def not_run(command: str, why: str) -> dict:
    return {"status": NOT_RUN, "why": why, "command": command}


class ReportContext:
    def __init__(self, take_dir: Path):
        self.input = take_dir
        self.root = take_dir.parent if take_dir.is_file() else take_dir
        self.take = None
        self.take_error = None
        self.paths = TakePaths.of(self.root)
        self.analysis = self.paths.analysis
        self.notes: list[dict] = []          # {source, text}
        self.arg = shlex.quote(str(take_dir))
        self.make_plots = True
        self.plots = None                    # product_plots.Plots of this run, when drawn
        self._tb_ok = False                  # the time base could be built

    def cmd(self, template: str) -> str:
        return template.replace("TAKE", self.arg)

    def note(self, source: str, text) -> None:
        self.notes.append({"source": source, "text": str(text)})

    def img(self, path: Path) -> str:
        rel = os.path.relpath(Path(path), self.analysis)
        return "/".join(quote(part) for part in Path(rel).as_posix().split("/"))

    @property
    def truth_dir(self) -> Path | None:
        if self.take is not None and self.take.ground_truth is not None:
            return Path(self.take.ground_truth).parent
        return None
