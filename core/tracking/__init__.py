"""Body tracks: the vent in uplook cameras, canopy and payload in ground gimbal cameras (TSPI), and the canopy from the payload's upward camera; their files and smoothing."""
