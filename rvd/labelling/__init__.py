"""Automatic labelling (paper section III): drives in, a dataset out (docs/labelling.md).

Modules, one per step: :mod:`~rvd.labelling.combine` (B's detections into A, the joint
region, eq. 4), :mod:`~rvd.labelling.radar_channels` (ego-motion subtraction, eq. 5, circles),
:mod:`~rvd.labelling.crop` (bonnet/sky crop, downscale by 2, box rule),
:mod:`~rvd.labelling.splits` (70/10/20 in time order), :mod:`~rvd.labelling.stats` (counts by
class, size and source), :mod:`~rvd.labelling.pipeline` (``label_drives``) and
:mod:`~rvd.labelling.quality` (Table I).
"""

from __future__ import annotations

from rvd.labelling.pipeline import STAGES, LabelSettings, Timings, label_drives
from rvd.timing import StageTimer

__all__ = ["STAGES", "LabelSettings", "StageTimer", "Timings", "label_drives"]
