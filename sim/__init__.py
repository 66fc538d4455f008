"""sim: traffic for the harness (SUMO through libsumo, or highway-env), behind one interface.

``sim`` imports neither ``sensors`` nor ``rvd`` (DESIGN.md, Boundaries).
"""
