"""Package data: the sample clip of ``steptrack demo`` and its first-frame boxes.

``demo_flies.mp4`` is 150 frames of the SLEAP two-fly example recording (Clear BSD); see
README.md here for its provenance and ``benchmarks/make_demo_clip.py`` to regenerate it.
"""

DEMO_VIDEO = "demo_flies.mp4"
DEMO_BOXES = "demo_flies_boxes.json"
