"""Synthetic takes with ground truth: footage rendered from a known scene through known cameras.

    make_uplook_take(out_dir, ...)   the NASA ASPIRE three-camera uplook system (uplook.py)
                                     looking at an 80-gore disk-gap-band parachute (dgb_canopy.py)
"""
from .uplook import make_uplook_take

__all__ = ["make_uplook_take"]
