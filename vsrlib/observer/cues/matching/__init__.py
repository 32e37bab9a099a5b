"""Stereo matching seeded by a coarse initial disparity estimate (Section 5 step 3).

The stereo module of Abbott & Ahuja (1988): it receives a rectified, parallel-axis pair
(Section 6.2) and a coarse initial disparity estimate (from the focus grid), turns the
estimate into a search window along each epipolar line, and refines it into a dense
disparity map. It never searches the full disparity range: at pixel ``(r, c)`` with
prior disparity ``p`` only the integer disparities ``round(p) - h .. round(p) + h``
(clipped to ``0 .. c``, so that the right pixel ``(r, c - d)`` exists) are compared, so
time and memory scale as ``H * W * (2h + 1)``, independent of the scene's disparity
range. With a wrong prior the matcher mostly returns *no* disparity, not confident wrong
ones (the paper's Figure 11).

Modules (import each name from the module that defines it):

``seeded``
    :func:`~vsrlib.observer.cues.matching.seeded.match_seeded`, the entry point: checks
    the options, turns the prior into per-pixel windows, runs a backend
    (:data:`~vsrlib.observer.cues.matching.seeded.BACKENDS`) and the optional final
    refinement.
``result``
    :class:`~vsrlib.observer.cues.matching.result.MatchResult` (what a match returns)
    and :func:`~vsrlib.observer.cues.matching.result.check_pair` (the image pair check).
``census``
    The census transform (Zabih & Woodfill 1994), of a whole image or of a lattice of
    pixels: the matching cost of both backends' evidence test.
``sgm``
    The numpy backend (the reference): census cost volume inside the windows,
    semi-global aggregation along 8 or 4 paths, and the four rejection tests (window
    edge, uniqueness, evidence, left-right).
``opencv_backend``
    The default backend: OpenCV's StereoSGBM once per rectangle of constant rounded
    prior, shifted to that rectangle's window, and the evidence test on a lattice.
``refine``
    :func:`~vsrlib.observer.cues.matching.refine.refine_disparity`: one local
    least-squares (Lucas-Kanade) step along the epipolar line, against pixel locking.
``triangulate``
    Geometry of a parallel-axis pair: disparity to points and depth to disparity.
``precision``
    :func:`~vsrlib.observer.cues.matching.precision.disparity_precision`: each
    disparity's standard deviation from its window's gradient and matching cost (the
    bound of the refinement's least squares).

Conventions: images are indexed ``(row, col)``; a left pixel ``(r, c)`` with disparity
``d >= 0`` matches the right pixel ``(r, c - d)``; disparities in pixels, points in
metres in the left camera frame (x right, y down, z forward).

Performance (``python benchmarks/bench_stereo.py --repeats 9 --no-lab`` on the
project's 2-core machine; medians, methods interleaved in rotated order; all
single-threaded; the machine is shared, so wall times vary by 10-30% between runs).
Motorcycle (500 x 741, prior rounded to 8 px, ``half_width=15``, 31 labels in 32
StereoSGBM disparities): opencv backend 0.110 s, bad-2.0 0.181, density 0.901; numpy
backend 1.18 s, 0.183, 0.889; full-range StereoSGBM (64 disparities) 0.121 s, 0.184,
0.871. So the default backend is at least as accurate as full-range SGBM and about 10%
faster (0.91 of SGBM's time, ratio of medians; 0.90-0.95 in other runs), not more:
StereoSGBM's time per pixel is about 90 ns plus 4.5 ns per disparity, so halving the
disparities saves only about a third, and the evidence lattice (about 15 ms) and the
1 px margins take part of that. A 512 x 512 slanted plane with ``half_width=6`` (16
disparities): opencv 0.055 s, numpy 0.49 s, full SGBM (80 disparities) 0.093 s. In the
numpy backend about half the time is the SGM recursion, a quarter the left-right check;
time and memory scale as ``H * W * (2 half_width + 1)``; the opencv backend's as
``H * W * (a + b n)`` with ``n`` the window rounded up to 16.

References
----------
.. [1] A. L. Abbott and N. Ahuja, "Surface reconstruction by dynamic
       integration of focus, camera vergence, and stereo", Proc. ICCV 1988,
       Section 5 step 3 and Section 6.2.
.. [2] W. Hoff and N. Ahuja, "Extracting surfaces from stereo images: an
       integrated approach", Proc. ICCV 1987, pp. 284-294 [Hoff87].
.. [3] H. Hirschmuller, "Stereo processing by semiglobal matching and mutual
       information", IEEE TPAMI 30(2):328-341, 2008.
.. [4] R. Zabih and J. Woodfill, "Non-parametric local transforms for
       computing visual correspondence", ECCV 1994.
"""
