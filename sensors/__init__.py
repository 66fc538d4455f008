"""sensors: the harness's sensor models: the camera rig rendered with pyrender (``sensors.render``),
the dual-beam radar (``sensors.radar``), ego-motion (``sensors.egomotion``), the sensor clocks
(``sensors.clocks``), the emulated labelling detector (``sensors.detector_emulation``) and the rig
(``sensors.rig``).

A model takes its own settings and parts, never a whole scenario. ``sensors`` imports ``sim``'s state
types and stream registry and, of ``rvd``, only the recording schema and shared primitives, so the
harness writes drives in exactly the format ``rvd`` reads (docs/architecture.md). Orchestration
(scenarios, recording a drive, the study, the commands) lives in ``harness``.
"""
