"""Physical effects: each owns its parameters, its kernel calls and its part of the stress.

An effect absent from a scene is simply not in the engine's list: no kernel call, no memory.
The engine calls, once per force evaluation and in this order: ``prepare`` (per-pair state to the
current geometry), ``assemble`` (resistance blocks and right-hand side), and after the velocity
solve ``measure`` (stress, dissipation) and, once per step, ``advance`` (per-pair state in time).
"""
from .contacts import Contacts
from .lubrication import Lubrication
from .stokes_drag import StokesDrag

__all__ = ["Contacts", "Lubrication", "StokesDrag"]
