"""sensors: the harness's camera rig, radar, ego-motion, clocks and drive recorder.

``sensors`` imports ``sim``'s state types (never its backends directly in hot code) and
``rvd``'s recording schema, so the harness writes drives in exactly the format ``rvd``
reads (DESIGN.md, Boundaries).
"""
