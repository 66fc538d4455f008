"""The one exception ``sim`` raises for a traffic run that cannot be made.

``sim`` imports neither ``sensors`` nor ``rvd`` (docs/architecture.md, "The packages and the arrows"), so it has its own
exception; the ``rvd traffic`` command (``harness.commands.traffic``) turns it into
``rvd.errors.UserError``. The message is one line: what failed and, for SUMO, what SUMO said.
"""

from __future__ import annotations


class TrafficError(RuntimeError):
    """A traffic backend could not start or run (bad network, bad routes, missing package)."""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(str(message).split()))
