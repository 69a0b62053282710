"""Calibration targets: their description (BOARD.toml) and their detection in images."""
