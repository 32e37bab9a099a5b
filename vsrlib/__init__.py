"""vsrlib: active surface reconstruction on a virtual stereo head.

A reproduction of A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic
integration of focus, camera vergence, and stereo", ICCV 1988.

The packages (docs/architecture.md has the whole picture):

* :mod:`vsrlib.world`: the simulated scene and the virtual head that images it;
* :mod:`vsrlib.common`: what both sides know (head kinematics and motors, optics,
  transforms, argument checks, file writing);
* :mod:`vsrlib.observer`: the paper's algorithm, by cue and by the three steps of
  Section 5; it holds only a :class:`vsrlib.observer.device.HeadDevice`;
* :mod:`vsrlib.evaluate`: the only code that reads truth and estimates together;
* :mod:`vsrlib.figures`: plotting for the notebooks;
* :mod:`vsrlib.study`: the drivers (notebook runner, command line, exploration widget).

Units inside the code are metres and radians; degrees appear only at the edges.
"""

__version__ = "0.1.0"
