"""Synthetic takes with ground truth: footage rendered from a known scene through known cameras.

    make_uplook_take(out_dir, ...)            the NASA ASPIRE three-camera uplook system (uplook.py)
                                              looking at an 80-gore disk-gap-band parachute (dgb_canopy.py)
    make_ground_take(out_dir, ...)            gimbal ground cameras tracking a descending canopy and
                                              payload (ground_cameras.py, paper 000 Sec. III)
    make_payload_camera_take(out_dir, ...)    the payload's upward camera watching a canopy with a red and
                                              a green panel (payload_camera.py, paper 000 Sec. II)
"""
from .ground_cameras import make_ground_take
from .payload_camera import make_payload_camera_take
from .uplook import make_uplook_take

__all__ = ["make_ground_take", "make_payload_camera_take", "make_uplook_take"]
