"""The composite surface map of Section 4, one idea per module.

- :mod:`~vsrlib.observer.map.field`: directions about home (angles, unit vectors, fields).
- :mod:`~vsrlib.observer.map.patch`: one fixation's surface patch in the home frame.
- :mod:`~vsrlib.observer.map.surface_map`: the map (cells in azimuth x elevation), merging,
  segments and border.
- :mod:`~vsrlib.observer.map.range_prediction`: ranges predicted past the map's border.
- :mod:`~vsrlib.observer.map.occlusion`: occlusion by projection (Figure 3) and lines of sight.
- :mod:`~vsrlib.observer.map.io`: the map's files (``.npz``, PLY).
- :mod:`~vsrlib.observer.map.checks`: argument checks the modules share.
"""
