"""Model bundles: a folder with memory.onnx, frame.onnx and model.json.

:mod:`.bundle` finds and loads a bundle (``steptrack.load``), :mod:`.manifest` checks its
``model.json`` value by value and its graphs against it, :mod:`.spec` is the checked
manifest (:class:`~steptrack.model.spec.ModelSpec`), :mod:`.session` runs its two graphs
in onnxruntime (``OrtRunner``, ``load_runner``, ``RunnerCache``).
"""
