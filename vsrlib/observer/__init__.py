"""The observer: the paper's algorithm, seeing only images and motor positions.

Organised as the paper is:

* :mod:`~vsrlib.observer.device`: the :class:`~vsrlib.observer.device.HeadDevice`
  protocol, the observer's only handle on the head;
* :mod:`~vsrlib.observer.cues`: the three depth cues and what they rest on: focus
  (criteria, search, grids, Section 2.3), the lens-law calibration (6.1), vergence
  geometry and NCC registration (2.2), stereo matching (2.1);
* the three steps of Section 5: :mod:`~vsrlib.observer.select` (step 1, target
  selection), :mod:`~vsrlib.observer.fixate` (step 2, exploratory fixation),
  :mod:`~vsrlib.observer.estimate` (step 3, seeds, seeded stereo and the merge filter);
* :mod:`~vsrlib.observer.map`: the composite surface map in the home frame (Section 4);
* :mod:`~vsrlib.observer.loop`: the loop of Section 5 that runs the steps;
* :mod:`~vsrlib.observer.ablation`: each cue alone over the same scan (the abstract's
  claim), observer code too, so the same rule binds it.

No module here imports :mod:`vsrlib.world`, :mod:`vsrlib.evaluate`, :mod:`vsrlib.figures`
or :mod:`vsrlib.study` (import-linter contracts in ``pyproject.toml``).
"""
