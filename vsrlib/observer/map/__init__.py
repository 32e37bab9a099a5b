"""The composite surface map of Section 4: patches in the home frame, merging, range
prediction past the map's border, and occlusion regions by projection (Figure 3)."""
