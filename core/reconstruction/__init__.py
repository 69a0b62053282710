"""Per frame set reconstruction: SIFT features, epipolar matching, feature tracks and triplets, in-flight pose correction, triangulated and cleaned clouds, their store and PLY export."""
