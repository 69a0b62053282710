"""Geometry: the camera model, rotations, triangulation, rig calibration files and their formats, and the maths of Blender's cameras."""
