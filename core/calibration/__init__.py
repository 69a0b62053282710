"""Rig calibration from target-board footage: board detection (boards/), the joint fit, its job and its overlays."""
