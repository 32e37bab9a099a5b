"""The study's drivers: the notebook runner and report (:mod:`~vsrlib.study.reproduce`),
the ``reconstruct`` command line (:mod:`~vsrlib.study.cli_reconstruct`) and the
interactive head of notebook 00 (:mod:`~vsrlib.study.explore`).

Drivers may import every other package; nothing imports them but ``__main__``.
"""
