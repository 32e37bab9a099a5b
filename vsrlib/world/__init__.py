"""The simulated world: what the real system could not see.

* :mod:`~vsrlib.world.scene`: analytic primitives, scene files, ray casting (ground truth);
* :mod:`~vsrlib.world.texture`: band-limited surface textures;
* :mod:`~vsrlib.world.render`: the :class:`~vsrlib.world.render.VirtualHead` that turns a
  scene and a head state into 8-bit images through thin lenses, and its two handles:
  ``.device`` for the observer and ``.truth`` for evaluation;
* :mod:`~vsrlib.world.rig`: the focus-calibration rig of Section 6.1 (a test object at
  known distances);
* :mod:`~vsrlib.world.focus_motor`: a hidden focus motor whose law bows away from the fitted
  model's form (out-of-sample calibration; the default world's motor is linear).

Nothing here imports the observer (an import-linter contract in ``pyproject.toml``).
"""
