"""Time to key one track empty (location and two custom properties) for the bench table."""
from __future__ import annotations

import time

import bpy
import numpy as np

from .animation import key_track


def bench_keying(n_frames: int = 5000, repeats: int = 3) -> dict:
    """Seconds to key an empty's location + reproj_px + n_views over n_frames (one frame in
    ten rejected, as a real track has), best of `repeats`. Leaves nothing behind."""
    rng = np.random.default_rng(0)
    frames = np.arange(n_frames)
    xyz = np.cumsum(rng.normal(0.0, 0.01, (n_frames, 3)), axis=0)
    xyz[::10] = np.nan
    props = {"reproj_px": np.where(np.isnan(xyz[:, 0]), np.nan, rng.uniform(0.0, 1.0, n_frames)),
             "n_views": rng.integers(0, 4, n_frames).astype(float)}
    obj = bpy.data.objects.new("ChuteScope keying bench", None)
    times = []
    try:
        for _ in range(repeats):
            t0 = time.perf_counter()
            key_track(obj, frames, xyz, props)
            times.append(time.perf_counter() - t0)
    finally:
        action = obj.animation_data.action if obj.animation_data else None
        bpy.data.objects.remove(obj)
        if action is not None and action.users == 0:
            bpy.data.actions.remove(action)
    keys = int(3 * np.isfinite(xyz[:, 0]).sum() + np.isfinite(props["reproj_px"]).sum() + n_frames)
    return {"n_frames": n_frames, "keys": keys, "seconds": min(times), "seconds_all": times,
            "blender": bpy.app.version_string}
