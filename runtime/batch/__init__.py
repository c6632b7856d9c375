"""Many videos, one call: ``steptrack batch`` on a Dask cluster (needs ``steptrack[batch]``).

- :mod:`.videos` reads what to track (a manifest CSV, a folder or a glob of videos);
- :mod:`.tasks` turns each video into a :class:`~steptrack.batch.tasks.Task` (its
  :class:`~steptrack.job.TrackJob`, the output names, what ``--resume`` compares) and
  writes ``summary.csv``;
- :mod:`.worker` runs one task's job on a worker: the same :func:`steptrack.job.run` as
  ``steptrack track``, with the model loaded once per worker process;
- :mod:`.run` schedules the tasks on a ``LocalCluster`` or an existing scheduler.

Only :mod:`.run` imports Dask, and only when a batch starts: ``import steptrack`` and
``import steptrack.batch`` never do.
"""
