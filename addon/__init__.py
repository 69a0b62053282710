"""Blender glue, used by the operators and panels like a library: properties and preferences,
compat (the 3.4 / 4.2+ API differences), the modal job loop, and the scene builders (cameras,
clips, rig frame, point clouds, track empties, product keys, skirt curves, FEA overlay).
Registration is the root's registration.py."""
