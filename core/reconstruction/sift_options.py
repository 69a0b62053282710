"""SIFT settings, apart from the detector (core/reconstruction/features.py) so that the Blender preferences
can show their defaults without OpenCV installed."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SiftOptions:
    max_features: int = 0              # 0 = every feature SIFT finds
    contrast_threshold: float = 0.02   # OpenCV's default 0.04 finds too few on dark fabric
    edge_threshold: float = 10.0       # 30 gives 16 % more accurate triplets, but edge-like keypoints on the
                                       # canopy's outline push the pairwise cloud's hull out (area +3 %)
    octave_layers: int = 3
    sigma: float = 1.6
    gamma: float = 0.5                 # 8-bit mapping: brightness**gamma stretches the dark canopy
    thin_line_contrast: float = 0.0    # > 0: dark lines under 3 px wide, this much (of the 8-bit scale) darker
                                       # than their surroundings, are painted over before detection


def finest_octave_size_px(options: SiftOptions) -> float:
    """Largest keypoint size (OpenCV's `size`, pixels of the frame) of SIFT's finest octave, the
    doubled image: sigma * 2**((layer + offset) / layers) for layer 1..layers and a sub-layer
    offset of at most +-0.5, so below sigma * 2**(1 + 0.5 / layers); the next octave starts there."""
    return options.sigma * 2.0 ** (1.0 + 0.5 / options.octave_layers)
