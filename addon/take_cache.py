"""The scene's take, parsed once per version of its take.toml: panels and operator polls run on
every redraw, and must not re-read the file each time."""
from __future__ import annotations

import os

from ..core.footage.take import Take, load_take

_cache: dict[str, tuple[int, Take]] = {}


def scene_take(scene) -> Take:
    """The take imported into `scene` (raises ChuteScopeError when it cannot be read)."""
    path = scene.chutescope.take_path
    try:
        stamp = os.stat(path).st_mtime_ns
    except OSError:
        stamp = -1
    cached = _cache.get(path)
    if cached is None or cached[0] != stamp:
        _cache.clear()  # one take per Blender session at a time is the common case
        _cache[path] = (stamp, load_take(path))
    return _cache[path][1]
