"""Natural sort order: frame_2 before frame_10, cam_2 before cam_10 (case-insensitive)."""
import re


def natural_key(text) -> list:
    return [(0, int(part), "") if part.isdigit() else (1, 0, part.lower())
            for part in re.split(r"(\d+)", str(text)) if part != ""]
