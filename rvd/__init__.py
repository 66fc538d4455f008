"""rvd: distant vehicle detection using radar and vision (Chadwick, Maddern, Newman).

The paper's system as it would run on a real car's recordings: automatic labelling
(section III), radar image channels, the SSD detector with a radar branch (section IV),
training and evaluation by object size (sections V-VI). `rvd` never imports the
simulation harness (`sim`, `sensors`); it reads drives as a real car recorded them.
"""

from __future__ import annotations

__version__ = "0.1.0"
