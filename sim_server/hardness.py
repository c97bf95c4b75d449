"""Are the contacts hard enough for the protocol?  The model's springs stand in for hard spheres.

Two limits on the largest overlap ``delta`` (units of the small radius ``a``):

* every protocol: ``delta <= 0.03`` — docs/physics.md#hardness: "overlaps below a few percent of a at the
  highest stresses reached";
* protocols with an oscillation of strain amplitude ``gamma0`` (SO, AO, biaxial, pure and
  controlled oscillation): ``delta <= gamma0``.  A cycle displaces touching neighbours by about
  ``2 gamma0 a``; a contact holds a normal overlap ``delta`` and, before it slides, a tangential
  stretch ``mu kn delta / kt`` (``2 delta`` for ``mu = 1``, ``kt = kn / 2``).  When these are as
  large as the cycle's displacement, the springs store the oscillation elastically instead of
  breaking and re-forming contacts, and the OCS effect is lost (measured at phi = 0.56: kn = 1e5
  gives overlaps of 6-10 % of a and an AO viscosity that changes 5x with alpha; see docs/accuracy.md).

Stick and slip are solved implicitly (an active set, :mod:`sim_server.kernels.contacts`), so a
step may slip a contact by more than its Coulomb range ``2 delta`` without the friction going
wrong; stiffer contacts cost more solver iterations and active-set passes, not accuracy.

Pure functions of the protocol object and the measured overlap; the run summary reports the verdict.
"""
from __future__ import annotations

import math

__all__ = ["HARD_OVERLAP", "OSCILLATION_FRACTION", "limit_for", "overlap_limit", "stiffness_warning"]

#: largest overlap (units of a) for hard-sphere behaviour under any protocol
HARD_OVERLAP = 0.03
#: largest overlap as a fraction of the oscillation amplitude gamma0
OSCILLATION_FRACTION = 1.0


def limit_for(gamma0: float) -> tuple[float, str]:
    """The largest acceptable overlap (units of a) for an oscillation of amplitude ``gamma0``
    (0: none), and the rule that sets it."""
    if gamma0 > 0.0 and OSCILLATION_FRACTION * gamma0 < HARD_OVERLAP:
        return OSCILLATION_FRACTION * gamma0, f"the oscillation amplitude gamma0 = {gamma0:g}"
    return HARD_OVERLAP, "a few percent of a (hard-sphere limit)"


def overlap_limit(flow) -> tuple[float, str]:
    """:func:`limit_for` the oscillation of ``flow``, as the flow answers it
    (:meth:`protocols.flows.Flow.oscillation_amplitude`: 0 when its frequencies are zero, e.g. SO
    at omega = 0)."""
    return limit_for(flow.oscillation_amplitude())


def stiffness_warning(max_overlap: float, flow) -> str | None:
    """A one-line warning when ``max_overlap`` exceeds :func:`overlap_limit`, else None."""
    if not math.isfinite(max_overlap):
        return None
    limit, rule = overlap_limit(flow)
    if max_overlap <= limit:
        return None
    return (f"contacts too soft for this protocol: largest overlap {max_overlap:.3g} a exceeds {limit:.3g} a "
            f"({rule}); raise physics.contacts.kn (overlap ~ 1/kn) by about {max_overlap / limit:.1f}x")
