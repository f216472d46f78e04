"""Benchmarks that train and score.

The accuracy benchmark (``voke bench-accuracy``, :mod:`~voke.benchmarks.accuracy`), its recipe
search (``--search``, :mod:`~voke.benchmarks.search`) and the cost of a training step
(``voke bench --train``, :mod:`~voke.benchmarks.training_speed`). The live path's speed
(``voke bench``) is :mod:`voke.bench`.

They sit above training and evaluation: each one renders or reads a dataset, trains and scores.
"""
