"""Where a take's results live: the one place the layout under TAKE/analysis/ is spelled out.

    paths = take.paths                      # or TakePaths.of(take_root) without loading the take
    paths.clouds / "frame_000012.npz"

Users' scripts and the report read these folders by name: add to them, never rename."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

ANALYSIS = "analysis"


@dataclass(frozen=True)
class TakePaths:
    analysis: Path

    @classmethod
    def of(cls, take_root: str | Path) -> "TakePaths":
        return cls(Path(take_root) / ANALYSIS)

    @property
    def clouds(self) -> Path:
        """Per frame set point clouds (core.reconstruction.cloud_store)."""
        return self.analysis / "clouds"

    @property
    def pose(self) -> Path:
        """The in-flight pose correction: its rig and report."""
        return self.analysis / "pose_correction"

    @property
    def pose_rig(self) -> Path:
        return self.pose / "rig_corrected.toml"

    @property
    def reconstruct_run(self) -> Path:
        """The last reconstruction's summary: which rig and options made the clouds."""
        return self.analysis / "reconstruct_run.json"

    @property
    def tracks(self) -> Path:
        """Body paths: vent, canopy, payload, canopy-relative, hand tracks (core.tracking.track_files)."""
        return self.analysis / "tracks"

    @property
    def products(self) -> Path:
        return self.analysis / "products"

    @property
    def fea(self) -> Path:
        return self.analysis / "fea"

    @property
    def calibration(self) -> Path:
        return self.analysis / "calibration"

    @property
    def flat_field(self) -> Path:
        return self.analysis / "flat_field"

    @property
    def export(self) -> Path:
        return self.analysis / "export"

    @property
    def blender(self) -> Path:
        """What the Blender scene builds for itself (undistorted footage)."""
        return self.analysis / "blender"

    @property
    def report(self) -> Path:
        return self.analysis / "report.html"
