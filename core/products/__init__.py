"""The engineering products: projected area, tilt, velocities, skirt contours, profile (canopy); swing frequency, plumb angle, angle of attack (system); their plots (plots/)."""
