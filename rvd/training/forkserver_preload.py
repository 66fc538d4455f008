"""Imported by the DataLoader's forkserver as it starts (``multiprocessing.set_forkserver_preload``), nowhere else.

Two effects (:func:`rvd.training.data.make_loader` asks for it):

* the forkserver dies with the training process that started it (:func:`rvd.training.lifeline.die_with_parent`),
  so ``kill -9`` of ``rvd train`` leaves no forkserver behind;
* torch, numpy, OpenCV and the training code are imported once, here, instead of in every loader worker
  forked from it (the first batch comes sooner with several workers).
"""

from __future__ import annotations

from rvd.training.lifeline import die_with_parent

die_with_parent()

import rvd.training.data  # noqa: E402,F401 - the modules every worker needs, imported once before forking
