"""Readers and writers of multi-camera calibration files, one module per format.

Each module offers ``load(path, ...) -> Rig`` with translations in the file's own units
(``core.geometry.rig_io`` converts to metres and validates), and, where the format is writable,
``save(rig, path) -> Path``. Use ``core.geometry.rig_io.load_rig`` / ``save_rig`` rather than these.
"""
