"""The clouds of the frame sets finished so far, shown while Reconstruct runs: rebuilt when new
frames are on disk, at most every LIVE_PERIOD_S and never more than a tenth of the time (a
rebuild runs on Blender's main thread)."""
from __future__ import annotations

import time

from ..core.errors import ChuteScopeError


class LiveClouds:
    LIVE_PERIOD_S = 0.5
    last = None   # the latest run's, for its figures

    def __init__(self, take):
        self.clouds_dir = take.paths.clouds
        self.take_root = take.root
        self.shown = None
        self.next_check = 0.0
        self.updates, self.max_update_ms = 0, 0.0   # what the live display cost the main thread

    def update(self, context) -> bool:
        """Rebuild the clouds when frames were added; True when the viewport changed."""
        from ..core.reconstruction.cloud_store import finished_frames
        from .point_cloud import import_take_clouds

        now = time.perf_counter()
        if now < self.next_check:
            return False
        n = len(finished_frames(self.clouds_dir)) if self.clouds_dir.is_dir() else 0
        if n == 0:          # nothing yet: a directory listing per tick, so the first frame shows at once
            return False
        self.next_check = now + self.LIVE_PERIOD_S
        if n == self.shown:
            return False
        try:
            import_take_clouds(self.take_root, scene=context.scene)
        except (ChuteScopeError, OSError, ValueError):
            return False  # a frame being written: the next tick tries again
        spent = time.perf_counter() - now
        self.next_check = now + max(self.LIVE_PERIOD_S, 10.0 * spent)
        self.shown = n
        self.updates, self.max_update_ms = self.updates + 1, max(self.max_update_ms, 1000.0 * spent)
        return True
