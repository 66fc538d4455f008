"""Any detector, scored by the same code: the interface, its three routes, and rvd's own systems through it.

- :mod:`rvd.detectors.interface`: what a detector is (``name``, ``input``, ``detect(batch)``), the
  batches it is given (:class:`CropBatch`, :class:`FramesBatch`) and what it returns (:class:`Detections`);
  ``module:factory`` loading.
- :mod:`rvd.detectors.running`: batches from a dataset, boxes back to the dataset's frame and classes.
- :mod:`rvd.detectors.systems`: the systems scored (built in, in-process, file), :mod:`rvd.detectors.command`
  (a command outside Python), :mod:`rvd.detectors.ssd_run` (rvd's trained runs).
- :mod:`rvd.detectors.scoring`: binned metrics, intervals, paired differences and leakage per dataset.
- :mod:`rvd.detectors.opencv_hog`: OpenCV's HOG people detector, the worked example.

docs/detectors.md is the user's page.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rvd.detectors.interface import (
    DEFAULT_BATCH,
    INPUTS,
    CropBatch,
    Detections,
    Detector,
    FrameRef,
    FramesBatch,
    load_factory,
    parse_args,
)
from rvd.detectors.systems import BUILTIN, BuiltinSystem, FileSystem, PythonSystem, System, check_names


@dataclass(frozen=True)
class SystemChoice:
    """The systems a command line names (``rvd stress``, ``rvd evaluate``): built-in names, ``--model`` runs,
    ``--detector`` factories with the ``--detector-arg`` KEY=VALUE arguments (given to each), ``--detector-cmd``
    commands seeing ``detector_input``, ``--detections NAME=FILE``, and ``--compare A,B`` pairs."""

    builtin: Sequence[str] = ()
    models: Sequence[str] = ()
    detectors: Sequence[str] = ()
    detector_args: Sequence[str] = ()
    detector_cmds: Sequence[str] = ()
    detector_input: str = "crop"
    detections: Sequence[str] = ()
    compare: Sequence[str] = ()


def build_systems(choice: SystemChoice, configured: Sequence[System] = ()) -> list[System]:
    """The systems of ``choice``, in this order: built in, ``--model`` runs, ``--detector`` factories,
    ``--detector-cmd`` commands (named ``command``, ``command-2``, ...), ``--detections``, then ``configured``
    (a SPEC's own). Every bad argument is one :class:`rvd.errors.UserError` line."""
    from rvd.detectors.command import CommandSystem
    from rvd.detectors.systems import parse_detections_arg

    systems: list[System] = [BuiltinSystem(b) for b in choice.builtin]
    for run in choice.models:
        systems.append(model_system(run))
    args = parse_args(choice.detector_args, "--detector-arg") if choice.detector_args else {}
    for spec in choice.detectors:
        systems.append(PythonSystem(load_factory(spec, args), factory=spec, args=args))
    for k, cmd in enumerate(choice.detector_cmds):
        systems.append(CommandSystem(cmd, name="command" if k == 0 else f"command-{k + 1}",
                                     input_kind=choice.detector_input))
    systems += [parse_detections_arg(item) for item in choice.detections]
    systems += list(configured)
    check_names(systems)
    return systems


def compare_pairs(names: Sequence[str], choice: SystemChoice) -> list[tuple[str, str]]:
    """The paired differences to compute: each further ``--model`` against the first, then each
    ``--compare A,B`` (one-line error for a name that is not a system)."""
    from rvd.detectors.ssd_run import run_system_name
    from rvd.errors import UserError

    m = [run_system_name(r) for r in choice.models]
    pairs = [(x, m[0]) for x in m[1:]]
    for item in choice.compare:
        a, sep, b = item.partition(",")
        if not sep or a not in names or b not in names or a == b:
            raise UserError(f"--compare {item}: expected A,B: two different systems of {', '.join(names)}")
        pairs.append((a, b))
    return pairs


def model_system(run: str) -> PythonSystem:
    """A trained run (``--model RUN``) as a system named ``model:<folder>``, through the in-process route."""
    from rvd.detectors.ssd_run import RunDetector, run_system_name

    return PythonSystem(RunDetector(run), name=run_system_name(run))


__all__ = ["BUILTIN", "DEFAULT_BATCH", "INPUTS", "BuiltinSystem", "CropBatch", "Detections", "Detector",
           "FileSystem", "FrameRef", "FramesBatch", "PythonSystem", "System", "SystemChoice", "build_systems",
           "compare_pairs", "load_factory", "model_system", "parse_args"]



