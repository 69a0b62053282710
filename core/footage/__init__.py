"""Footage: the take on disk and where its results go, frame sources, the time base, gimbal pointing, flat-field gain maps, and footage laid out by frame set."""
