"""Step 1 of Section 5: visual target selection, f(P) = k1 R(P) + k2 A(P, Pi) + k3 A(P, P0)
on the border of the map (Section 4.1.2, :mod:`~vsrlib.observer.select.targets`), and the
check of the chosen target against the map before the right camera is focused
(Section 6.3, :mod:`~vsrlib.observer.select.map_check`)."""
