"""Automatic contact stiffness (``physics.contacts.kn = "auto"``), as LF_DEM offers it.

The springs stand in for hard spheres, so what matters is the overlap they allow, not kn itself.
During the preshear (steady shear at ``rate``) kn is rescaled after every preshear window by the
ratio of the window's largest overlap to the target, ``kn <- kn * max_overlap / target`` (overlap
~ force / kn), each change limited to a factor 2 either way so that one noisy window cannot swing it.
The target is ``target_overlap``, or the oscillation amplitude gamma0 when that is smaller
(:func:`sim_server.hardness.limit_for`). At the end kn is multiplied by ``peak_rate / rate``, the
protocol's largest strain rate over the preshear's (stress, hence overlap, grows with the rate),
and frozen for the measured part. kt follows kn / 2 throughout.

Units: kn in the scene's units, 6 pi eta a rate_ref.
"""
from __future__ import annotations

import math

__all__ = ["KN_START", "KN_RANGE", "AutoStiffness"]

#: kn the preshear starts from (6 pi eta a rate_ref)
KN_START = 1e5
#: bounds of the automatic kn
KN_RANGE = (1e3, 1e9)
_MAX_FACTOR = 2.0


class AutoStiffness:
    """The rescaling rule; ``kn`` is the current value (scene units)."""

    def __init__(self, target_overlap: float, kn: float = KN_START):
        # the scene checked it where it came in (sim_server/scene_model.py)
        assert target_overlap > 0 and math.isfinite(target_overlap), \
            f"target_overlap must be > 0, got {target_overlap!r}"
        self.target = float(target_overlap)
        self.kn = float(kn)

    def update(self, max_overlap: float) -> float:
        """New kn after a window whose largest overlap was ``max_overlap`` (units of a)."""
        if max_overlap > 0 and math.isfinite(max_overlap):
            factor = min(max(max_overlap / self.target, 1 / _MAX_FACTOR), _MAX_FACTOR)
            self.kn = min(max(self.kn * factor, KN_RANGE[0]), KN_RANGE[1])
        return self.kn

    def freeze(self, peak_rate: float, rate: float) -> float:
        """kn for the measured part: scaled by the protocol's peak rate over the preshear's."""
        self.kn = min(max(self.kn * max(peak_rate / rate, 1.0), KN_RANGE[0]), KN_RANGE[1])
        return self.kn
