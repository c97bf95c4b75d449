"""The scene's plugin parameters, as the sim server announces them in its ``started`` event.

``detail.controller_params`` is the scene's ``[control.controller_params]`` table: parameters per
plugin name, e.g. ``{"pid": {"kp": 0.03, "ki": 0.5}}`` (gains for that scene's plant; the plugins'
defaults suit the surrogate). The controller host takes only the entry of the plugin it runs and
applies it with :func:`apply_announced`. Every byte of it is hostile until checked:

* the table and the entry must be JSON objects; an entry of more than :data:`MAX_ANNOUNCED`
  parameters is ignored whole;
* a name the plugin does not know is ignored (logged): the scene may have been written for a
  different version of the plugin;
* a parameter given on the host's own command line (``--param``) is not touched: the user wins;
* values must be JSON scalars, and parameters that name a local file (:data:`LOCAL_ONLY`, e.g.
  ``gain-scheduled``'s ``plant``) are never taken from the network;
* each value goes through the plugin's own ``configure`` checks (its ``ParamSpec`` validators), one
  parameter at a time: a refused value (NaN, wrong type, out of range) keeps the current value and
  is logged; nothing here raises.
"""
from __future__ import annotations

from typing import Any, Mapping

from protocols import wire

__all__ = ["MAX_ANNOUNCED", "LOCAL_ONLY", "apply_announced"]

MAX_ANNOUNCED = 64
"""Most parameters one plugin's entry of an announced table may hold (the shipped plugins have 10-20)."""
LOCAL_ONLY = frozenset({"plant"})
"""Parameter names refused from an announced table: their value may be a path the plugin reads."""


def _known(plugin: Any) -> set[str] | None:
    """The plugin's parameter names (its ``params`` mapping), or None if it does not expose them."""
    try:
        p = plugin.params
        p = p() if callable(p) else p
        return set(p) if isinstance(p, Mapping) else None
    except Exception:  # noqa: BLE001 - an optional attribute of a third-party plugin
        return None


def apply_announced(plugin: Any, plugin_name: str, table: Any, given: Mapping[str, Any]) -> str | None:
    """Configure ``plugin`` with its entry of the announced ``table`` (see the module docstring),
    skipping the names in ``given`` (the command line's parameters). Returns one log line saying
    what was applied, kept and refused, or None when the table has nothing for this plugin."""
    if table is None or table == {}:
        return None
    if not isinstance(table, dict):
        return f"ignored the scene's controller_params: not an object ({wire.clip(table)})"
    entry = table.get(plugin_name)
    if entry is None:
        names = ", ".join(repr(wire.safe_text(str(k), 40)) for k in list(table)[:8])
        return f"the scene's controller_params are for {names}, not {plugin_name!r}: plugin defaults and --param"
    if not isinstance(entry, dict) or len(entry) > MAX_ANNOUNCED:
        what = "not an object" if not isinstance(entry, dict) else f"{len(entry)} > {MAX_ANNOUNCED} parameters"
        return f"ignored the scene's {plugin_name!r} parameters: {what}"
    known = _known(plugin)
    applied, kept, unknown, refused = [], [], [], []
    for k, v in entry.items():
        name = wire.safe_text(str(k), 40)
        if k in given:
            kept.append(f"{name}={wire.clip(given[k], 40)}")
        elif known is not None and k not in known:
            unknown.append(repr(name))
        elif k in LOCAL_ONLY or not (v is None or isinstance(v, (bool, int, float, str))):
            refused.append(f"{name}={wire.clip(v, 40)} (not taken from the network: a local file or not a scalar)")
        else:
            try:
                plugin.configure({k: v})
                applied.append(f"{name}={wire.clip(v, 40)}")
            except Exception as exc:  # noqa: BLE001 - hostile value or plugin bug: keep the current value
                refused.append(f"{name}={wire.clip(v, 40)} ({wire.safe_text(str(exc), 120)})")
    parts = [f"scene's {plugin_name!r} parameters from the 'started' event: applied " + (", ".join(applied) or "none")]
    if kept:
        parts.append("--param kept " + ", ".join(kept))
    if unknown:
        parts.append("ignored unknown " + ", ".join(unknown))
    if refused:
        parts.append("refused (current value kept) " + "; ".join(refused))
    return "; ".join(parts)
