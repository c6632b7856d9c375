"""The tracking job, one library call under every front end.

``steptrack.track(video, boxes, out=...)`` (or ``steptrack.run(steptrack.TrackJob(...))``)
is what ``steptrack track`` parses its command line into, what ``steptrack batch`` sends
to each worker as it is, and what ``steptrack demo`` runs: it checks everything before a
file exists, locks its outputs, writes the run record, resumes and streams into the sinks.

Modules: :mod:`.request` (:class:`TrackJob`, :class:`RunSummary`), :mod:`.plan` (the job
checked against its files), :mod:`.checks`, :mod:`.record` (the run record ``resume``
compares), :mod:`.extras` (files made from the finished CSV), :mod:`.execute` (the run).
"""

from __future__ import annotations

from .execute import make_tracker, run, track
from .request import RunSummary, TrackJob

__all__ = ["RunSummary", "TrackJob", "make_tracker", "run", "track"]
