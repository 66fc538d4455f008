"""ASAM OpenSCENARIO 1.x, a documented subset (docs/openscenario.md), run inside the SUMO backend.

* :func:`load_openscenario` (``xosc``): parse and validate an .xosc with parameter overrides; anything
  outside the subset is refused in one line naming the file and the element (:class:`OpenScenarioError`).
* ``runtime``: the storyboard tick by tick, simulator-agnostic (:class:`~sim.openscenario.runtime.StoryRunner`).
* ``sumo``: the entities on the SUMO network and the commands of each tick
  (:class:`~sim.openscenario.sumo.SumoScript`, used by ``sim.sumo_backend``).

Pure Python over ``xml.etree`` (no OpenSCENARIO package at run time).
"""

from __future__ import annotations

from sim.openscenario.model import OpenScenario, Source
from sim.openscenario.xosc import SUBSET, OpenScenarioError, load_openscenario, sha256_file

__all__ = ["SUBSET", "OpenScenario", "OpenScenarioError", "Source", "load_openscenario", "sha256_file"]
