"""Pose labels: their types, readers, boxes drawn from them and train/test splits.

:mod:`.pose` (``PoseData``), :mod:`.readers` (``read_labels``: SLEAP, DeepLabCut, COCO),
:mod:`.dlc_labels` (DeepLabCut projects), :mod:`.label_boxes` (first-frame boxes from
labels), :mod:`.split` (the split file).
"""
