"""The densest volume fraction the random packing builds: one rule, read by the scene's edge check
(:mod:`sim_server.scene_model`) and by the packing itself (:mod:`sim_server.packing`).

Standard library only, so the scene can check it without loading the packing's kernels.
"""
from __future__ import annotations

__all__ = ["PHI_MAX"]

#: Upper limit (exclusive) on the target volume fraction. Random close packing of the 1:1.4
#: bidisperse mixture is ~0.64-0.65; the packing reaches 0.645 for n = 500 but not 0.65 and slows
#: steeply on the way, so 0.64 keeps a margin below the jamming point of any finite sample
#: (:mod:`sim_server.packing`, "Limits").
PHI_MAX = 0.64
