"""The tracking loop: frames from a source, through the tracker, into sinks.

:mod:`.pipeline` runs the loop and declares its seams (``FrameSource``,
``SteppingTracker``, ``Sink``); :mod:`.tracker` is the :class:`~steptrack.Tracker` facade;
:mod:`.step` holds the pure per-frame steps, :mod:`.drift`, :mod:`.reacquire` and
:mod:`.rescale` the rules for drift, lost targets and changing frame sizes.
"""
