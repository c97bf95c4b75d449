"""Physical effects: each owns its parameters, its kernel calls and its part of the stress.

Every effect implements the same small interface (:class:`~sim_server.effects.base.Effect`) and the
engine walks the scene's list of them without knowing which is which. An effect absent from a scene
is simply not in the list: no kernel call, no memory.
"""
from .base import Effect, Frame, Measurement
from .contacts import Contacts
from .friction import Friction
from .lubrication import Lubrication
from .stokes_drag import StokesDrag

__all__ = ["Contacts", "Effect", "Frame", "Friction", "Lubrication", "Measurement", "StokesDrag"]
