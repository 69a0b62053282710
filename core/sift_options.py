"""SIFT settings, apart from the detector (core/features.py) so that the Blender preferences
can show their defaults without OpenCV installed."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SiftOptions:
    max_features: int = 0              # 0 = every feature SIFT finds
    contrast_threshold: float = 0.02   # OpenCV's default 0.04 finds too few on dark fabric
    edge_threshold: float = 10.0
    octave_layers: int = 3
    sigma: float = 1.6
    gamma: float = 0.5                 # 8-bit mapping: brightness**gamma stretches the dark canopy
