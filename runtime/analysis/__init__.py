"""Scoring and describing tracks: pure library code, no command-line words.

* :mod:`steptrack.analysis.metrics`: pose and tracking metrics on arrays.
* :mod:`steptrack.analysis.ground_truth`: labels as frame-aligned ground-truth arrays.
* :mod:`steptrack.analysis.evaluation`: a tracks CSV scored against ground truth.
* :mod:`steptrack.analysis.report`: an evaluation as a text table and as JSON.
* :mod:`steptrack.analysis.behaviour`: speeds, distances and time moving.
* :mod:`steptrack.analysis.plots`: trajectory, speed and occupancy plots (matplotlib).

Errors about a parameter's value are :class:`steptrack.errors.ParameterError`, which a
front end reports under its own option names.
"""
