"""Plugin discovery through the entry point group ``shearloop.controllers``.

A package adds a controller by declaring, in its own ``pyproject.toml``::

    [project.entry-points."shearloop.controllers"]
    my-controller = "my_package.module:MyController"

where ``MyController()`` (no arguments) returns an object with the methods of
:class:`controller.plugin.ControllerPlugin`. The built-ins (``pid``, ``gain-scheduled``, ``extremum-seeking``) are
declared the same way in this project's ``pyproject.toml``, so they appear only when the project
is installed (``pip install -e .``).
"""
from __future__ import annotations

import importlib.metadata as md
from typing import Any, Mapping

from .plugin import ControllerPlugin

__all__ = ["GROUP", "PluginNotFound", "PluginLoadError", "entry_points", "available", "load"]

GROUP = "shearloop.controllers"

_REQUIRED = ("configure", "step", "state", "load_state", "telemetry")


class PluginNotFound(LookupError):
    """No plugin of that name is installed; the message lists the installed ones."""


class PluginLoadError(RuntimeError):
    """The entry point exists but does not give a usable plugin."""


def entry_points() -> dict[str, md.EntryPoint]:
    """Installed entry points of :data:`GROUP`, by name (the first one wins for duplicate names)."""
    out: dict[str, md.EntryPoint] = {}
    for ep in md.entry_points(group=GROUP):
        out.setdefault(ep.name, ep)
    return out


def _description(obj: Any) -> str:
    desc = getattr(obj, "description", None)
    if isinstance(desc, str) and desc.strip():
        return " ".join(desc.split())
    doc = (getattr(obj, "__doc__", None) or "").strip()
    return doc.splitlines()[0].strip() if doc else ""


def available() -> dict[str, str]:
    """``{name: one-line description}`` of every installed plugin (sorted by name).

    A plugin whose module cannot be imported is listed with the reason instead of a description.
    """
    out: dict[str, str] = {}
    for name, ep in sorted(entry_points().items()):
        try:
            out[name] = _description(ep.load())
        except Exception as exc:  # noqa: BLE001 - a broken third-party plugin must not break the listing
            out[name] = f"<cannot load {ep.value}: {type(exc).__name__}: {exc}>"
    return out


def load(name: str, params: Mapping[str, Any] | None = None) -> ControllerPlugin:
    """Instantiate the plugin ``name`` (and ``configure(params)`` it when given).

    Raises
    ------
    PluginNotFound
        ``name`` is not installed (the message lists the installed plugins).
    PluginLoadError
        The entry point cannot be imported or does not give a plugin.
    ValueError
        ``params`` are rejected by the plugin's ``configure``.
    """
    eps = entry_points()
    ep = eps.get(name)
    if ep is None:
        installed = ", ".join(sorted(eps)) or "none (is the project installed? pip install -e .)"
        raise PluginNotFound(f"unknown controller plugin {name!r}; installed: {installed}")
    try:
        factory = ep.load()
    except Exception as exc:  # noqa: BLE001
        raise PluginLoadError(f"controller plugin {name!r} ({ep.value}) cannot be imported: "
                              f"{type(exc).__name__}: {exc}") from exc
    try:
        plugin = factory()
    except Exception as exc:  # noqa: BLE001
        raise PluginLoadError(f"controller plugin {name!r} ({ep.value}) cannot be constructed: "
                              f"{type(exc).__name__}: {exc}") from exc
    missing = [m for m in _REQUIRED if not callable(getattr(plugin, m, None))]
    if missing:
        raise PluginLoadError(f"controller plugin {name!r} ({ep.value}) lacks {', '.join(missing)}; "
                              "see controller.plugin.ControllerPlugin")
    if not isinstance(getattr(plugin, "name", None), str):
        try:
            plugin.name = name  # type: ignore[attr-defined]
        except Exception:  # noqa: BLE001
            pass
    if params:
        plugin.configure(dict(params))
    return plugin
