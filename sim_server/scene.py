"""Scene files: TOML descriptions of a simulation, validated once at load.

A *scene* says which particles are simulated (``[system]``), which physical
effects act on them (``[physics.*]``), how the box is deformed
(``[protocol]``) and how the run is integrated and sampled (``[run]``).
Units: small-particle radius a = 1, solvent viscosity 1, time in units of
1/rate_ref.

Scenes are read from TOML, optionally modified by dotted-key overrides
(``physics.contacts.mu=0.5``), and validated into frozen, typed values
(:class:`Scene`).  Every problem is reported as a :class:`SceneError` whose
message names the scene, the dotted key and the problem in plain words::

    scene 'steady-shear': physics.contacts.mu: must be >= 0, got -1

Public API
----------
``list_scenes()``                     built-in scenes as (name, description), sorted
``load_scene(name_or_path, overrides=())``   built-in name or .toml path -> Scene
``scene_from_dict(data, name, overrides=())`` validate an in-memory scene table
``parse_override("a.b=1")``           -> (["a", "b"], 1)
``dumps_toml(table)``                 minimal TOML writer (used by Scene.to_toml; :mod:`sim_server.scene_toml`)
``Scene.to_dict()`` / ``Scene.to_toml()`` / ``Scene.effects()``

Physics effects (``lubrication``, ``stokes_drag``, ``contacts``, ``rotation``)
are present only when the scene says so: a missing table, a table with
``present = false`` or the value ``false`` in place of the table all mean
"absent"; ``true`` in place of the table means "present with defaults".
Keys in a table whose ``present = false`` are still checked, so typos are
caught and re-enabling it (``--set physics.lubrication.present=true``) uses
them.

Where the parts are: the validated values (:class:`Scene` and its tables, each field's bounds) in
:mod:`sim_server.scene_model`, the messages in :mod:`sim_server.scene_messages`, the TOML writer
in :mod:`sim_server.scene_toml`; this module reads files and overrides and validates them.
"""
from __future__ import annotations

import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Mapping, Optional, Sequence

from pydantic import BaseModel, Field, StrictBool, StrictStr, ValidationError, create_model

from protocols.flows_params import PARAM_RULES

from .scene_messages import SceneError, describe, fmt_got, quote_list, raise_problems, suggest
from .scene_model import (
    EFFECTS,
    PROTOCOL_PARAMS,
    ContactsConfig,
    ControlConfig,
    LubricationConfig,
    PlantConfig,
    ProtocolConfig,
    ProtocolName,
    RunConfig,
    Scene,
    StokesDragConfig,
    SystemConfig,
    max_particles,
    StrictModel,
    integer,
    number,
)
from .scene_toml import BARE_KEY, dumps_toml

__all__ = [
    "SceneError",
    "Scene",
    "SystemConfig",
    "LubricationConfig",
    "StokesDragConfig",
    "ContactsConfig",
    "ProtocolConfig",
    "RunConfig",
    "ControlConfig",
    "PlantConfig",
    "PROTOCOL_PARAMS",
    "EFFECTS",
    "max_particles",
    "list_scenes",
    "load_scene",
    "scene_from_dict",
    "parse_override",
    "dumps_toml",
]


# ---------------------------------------------------------------------------
# input (file) schema: the same tables plus the ``present`` switch
# ---------------------------------------------------------------------------

class _LubricationTable(LubricationConfig):
    present: StrictBool = True


class _StokesDragTable(StokesDragConfig):
    present: StrictBool = True


class _ContactsTable(ContactsConfig):
    present: StrictBool = True


class _RotationTable(StrictModel):
    present: StrictBool = True


class _PhysicsTable(StrictModel):
    lubrication: Optional[_LubricationTable] = None
    stokes_drag: Optional[_StokesDragTable] = None
    contacts: Optional[_ContactsTable] = None
    rotation: Optional[_RotationTable] = None


#: ``[protocol]``: the name and every protocol parameter, with the protocols' own defaults and bounds
#: (:data:`protocols.flows_params.PARAM_RULES`, the one statement of them).
_ProtocolTable = create_model(
    "_ProtocolTable", __base__=StrictModel, name=(ProtocolName, "SS"),
    **{k: ((integer if rule.whole else number)(**rule.bounds()), rule.default) for k, rule in PARAM_RULES.items()},
)


class _SceneFile(StrictModel):
    name: Annotated[StrictStr, Field(min_length=1)]
    description: StrictStr = ""
    system: SystemConfig = SystemConfig()
    physics: _PhysicsTable = _PhysicsTable()
    protocol: _ProtocolTable = _ProtocolTable()
    run: RunConfig = RunConfig()
    control: Optional[ControlConfig] = None
    plant: PlantConfig = PlantConfig()


_PHYSICS_EFFECTS = tuple(_PhysicsTable.model_fields)
_SECTION_ORDER = tuple(_SceneFile.model_fields)

# keys allowed at each table, for "did you mean" suggestions
_KEYS: dict[tuple[str, ...], tuple[str, ...]] = {
    (): tuple(_SceneFile.model_fields),
    ("system",): tuple(SystemConfig.model_fields),
    ("physics",): _PHYSICS_EFFECTS,
    ("physics", "lubrication"): tuple(_LubricationTable.model_fields),
    ("physics", "stokes_drag"): tuple(_StokesDragTable.model_fields),
    ("physics", "contacts"): tuple(_ContactsTable.model_fields),
    ("physics", "rotation"): tuple(_RotationTable.model_fields),
    ("protocol",): tuple(_ProtocolTable.model_fields),
    ("run",): tuple(RunConfig.model_fields),
    ("control",): tuple(ControlConfig.model_fields),
    ("plant",): tuple(PlantConfig.model_fields),
}


def _only_used_by(param: str) -> list[str]:
    return [p for p, names in PROTOCOL_PARAMS.items() if param in names]


# ---------------------------------------------------------------------------
# overrides
# ---------------------------------------------------------------------------

def parse_override(text: str) -> tuple[list[str], object]:
    """Parse ``"physics.contacts.mu=0.5"`` into ``(["physics", "contacts", "mu"], 0.5)``.

    The value is read as a TOML value (``0.5``, ``true``, ``"full"``,
    ``[1, 2]``); a bare word that is not valid TOML is taken as a string
    (``protocol.name=SO``).  Raises SceneError if there is no '=' or the key
    is not a dotted sequence of bare TOML keys.
    """
    if not isinstance(text, str) or "=" not in text:
        raise SceneError(
            f"override {text!r}: expected KEY=VALUE, e.g. physics.contacts.mu=0.5"
        )
    key, raw = text.split("=", 1)
    key, raw = key.strip(), raw.strip()
    parts = [p.strip() for p in key.split(".")]
    if not key or any(not p for p in parts):
        raise SceneError(f"override {text!r}: the key has an empty part (write e.g. physics.contacts.mu=0.5)")
    bad = [p for p in parts if not BARE_KEY.match(p)]
    if bad:
        raise SceneError(f"override {text!r}: {bad[0]!r} is not a valid key (letters, digits, '_' and '-' only)")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except (tomllib.TOMLDecodeError, ValueError, RecursionError):  # ValueError: an integer too long
        value = raw
    return parts, value


def _apply_override(data: dict[str, Any], path: list[str], value: Any) -> tuple[str, str] | None:
    """Set ``path`` to ``value`` in the raw scene table; returns (key, problem) or None."""
    node = data
    for i, part in enumerate(path[:-1]):
        child = node.get(part)
        is_effect = i == 1 and path[0] == "physics" and part in _PHYSICS_EFFECTS
        if child is None:
            child = node[part] = {}
        elif isinstance(child, bool) and is_effect:
            # `lubrication = false` then `lubrication.delta = ...`: stays absent
            # until `present = true` is set.
            child = node[part] = {"present": child}
        elif not isinstance(child, dict):
            return (".".join(path[: i + 1]),
                    f"is {fmt_got(child)}, not a table (cannot set '{'.'.join(path)}')")
        node = child
    last = path[-1]
    is_effect = len(path) == 2 and path[0] == "physics" and last in _PHYSICS_EFFECTS
    if is_effect and isinstance(value, bool) and isinstance(node.get(last), dict):
        # switch an existing table on/off, keeping its settings
        node[last]["present"] = value
    else:
        node[last] = value
    return None


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------

def _prepare(data: dict[str, Any]) -> tuple[dict[str, Any], list[tuple[tuple[str, ...], str]]]:
    """Normalise the raw table before pydantic sees it.

    * ``physics.<effect> = true|false`` -> ``{"present": true|false}``
    * protocol parameters that the chosen protocol does not use are reported
      (and removed, so they are not reported twice).
    """
    data = dict(data)
    problems: list[tuple[tuple[str, ...], str]] = []
    physics = data.get("physics")
    if isinstance(physics, dict):
        physics = dict(physics)
        for effect in _PHYSICS_EFFECTS:
            if isinstance(physics.get(effect), bool):
                physics[effect] = {"present": physics[effect]}
        data["physics"] = physics
    protocol = data.get("protocol")
    if isinstance(protocol, dict):
        name = protocol.get("name", "SS")
        if isinstance(name, str) and name in PROTOCOL_PARAMS:
            used = PROTOCOL_PARAMS[name]
            protocol = dict(protocol)
            for key in list(protocol):
                if key != "name" and key not in used and _only_used_by(key):
                    problems.append(
                        (("protocol", key),
                         f"only used by {quote_list(_only_used_by(key))}, not by '{name}'")
                    )
                    del protocol[key]
            data["protocol"] = protocol
    return data, problems


def _validate(data: Any, label: str, default_name: str, source: str,
              overridden: Sequence[tuple[str, ...]] = ()) -> Scene:
    if not isinstance(data, dict):
        raise_problems(label, [("", "a scene must be a TOML table")])
    data = dict(data)
    data.setdefault("name", default_name)
    data, early = _prepare(data)
    found: list[tuple[tuple[str, ...], str]] = list(early)
    parsed: _SceneFile | None = None
    try:
        parsed = _SceneFile.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors(include_url=False):
            found.append((tuple(str(p) for p in err["loc"]), describe(err, _KEYS)))
    if found:
        def order(item: tuple[tuple[str, ...], str]) -> int:
            head = item[0][0] if item[0] else ""
            return _SECTION_ORDER.index(head) if head in _SECTION_ORDER else len(_SECTION_ORDER)

        problems = []
        for loc, msg in sorted(found, key=order):
            if any(loc[: len(o)] == o or o[: len(loc)] == loc for o in overridden):
                msg += " (set by override)"
            problems.append((".".join(loc), msg))
        raise_problems(label, problems)
    assert parsed is not None
    if parsed.control is not None and parsed.protocol.name != "controlled":
        raise_problems(label, [("control", f"needs protocol.name = 'controlled', got '{parsed.protocol.name}'")])
    if parsed.plant.model == "surrogate" and parsed.control is None:
        raise_problems(label, [("plant.model", "'surrogate' needs a [control] table")])
    drag = parsed.physics.stokes_drag
    if drag is None or not drag.present:
        raise_problems(label, [("physics.stokes_drag", "is required: it is the only resistance of an isolated "
                                "particle (without it the velocity of a particle with no neighbour is undetermined)")])
    contacts = parsed.physics.contacts
    if contacts is not None and contacts.present and contacts.auto and parsed.run.preshear <= 0:
        raise_problems(label, [("physics.contacts.kn", "'auto' is chosen during the preshear: needs run.preshear > 0")])
    lubr = parsed.physics.lubrication
    if (contacts is not None and contacts.present and contacts.damping == "dashpot"
            and (lubr is None or not lubr.present)):
        raise_problems(label, [("physics.contacts.damping", "'dashpot' replaces the lubrication at contact: needs physics.lubrication")])
    if parsed.run.springs == "explicit" and (lubr is None or not lubr.present):
        raise_problems(label, [("run.springs", "'explicit' springs are stable only against a pair resistance larger "
                                "than k dt: needs physics.lubrication (with Stokes drag alone use 'implicit')")])
    if parsed.run.stress_split and (lubr is None or not lubr.present):
        raise_problems(label, [("run.stress_split", "the split by velocity source needs a velocity solve: needs physics.lubrication")])
    return _build(parsed, source)


def _build(f: _SceneFile, source: str) -> Scene:
    ph = f.physics

    def on(table: BaseModel | None, cls: type[BaseModel]) -> Any:
        if table is None or not table.present:  # type: ignore[attr-defined]
            return None
        return cls(**table.model_dump(exclude={"present"}))

    proto = f.protocol
    params = {k: getattr(proto, k) for k in PROTOCOL_PARAMS[proto.name]}
    return Scene(
        name=f.name,
        description=f.description,
        system=f.system,
        lubrication=on(ph.lubrication, LubricationConfig),
        stokes_drag=on(ph.stokes_drag, StokesDragConfig),
        contacts=on(ph.contacts, ContactsConfig),
        rotation=ph.rotation is not None and ph.rotation.present,
        protocol=ProtocolConfig(name=proto.name, params=params),
        run=f.run,
        control=f.control,
        plant=f.plant,
        source=source,
    )


def _with_overrides(data: dict[str, Any], overrides: Sequence[str], label: str) -> tuple[dict, list]:
    if isinstance(overrides, str):
        overrides = [overrides]
    data = _deepcopy(data)
    paths: list[tuple[str, ...]] = []
    problems: list[tuple[str, str]] = []
    for text in overrides:
        try:
            path, value = parse_override(text)
        except SceneError as exc:
            raise_problems(label, [("", str(exc))])
        problem = _apply_override(data, path, value)
        if problem:
            problems.append((problem[0], f"{problem[1]} (override {text!r})"))
        paths.append(tuple(path))
    if problems:
        raise_problems(label, problems)
    # Switching the protocol by override (`protocol.name=SS` on the `so`
    # scene) drops the scene's parameters that the new protocol does not use;
    # parameters set by overrides themselves are still checked.
    protocol = data.get("protocol")
    if ("protocol", "name") in paths and isinstance(protocol, dict):
        name = protocol.get("name")
        if isinstance(name, str) and name in PROTOCOL_PARAMS:
            for key in list(protocol):
                if (key != "name" and key not in PROTOCOL_PARAMS[name] and _only_used_by(key)
                        and ("protocol", key) not in paths):
                    del protocol[key]
    return data, paths


def _deepcopy(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _deepcopy(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_deepcopy(v) for v in x]
    return x


def scene_from_dict(data: Mapping[str, Any], name: str = "<dict>",
                    overrides: Sequence[str] = (), source: str = "") -> Scene:
    """Validate an in-memory scene table (e.g. ``Scene.to_dict()`` output)."""
    label = f"scene '{data.get('name', name) if isinstance(data, Mapping) else name}'"
    if not isinstance(data, Mapping):
        raise_problems(label, [("", "a scene must be a table")])
    raw, paths = _with_overrides(dict(data), overrides, label)
    return _validate(raw, label, name, source or name, paths)


# ---------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------

def _scene_dir() -> Any:
    return resources.files(__package__ or "sim_server").joinpath("scenes")


def _builtin_files() -> dict[str, Any]:
    out = {}
    for entry in _scene_dir().iterdir():
        if entry.is_file() and entry.name.endswith(".toml"):
            out[entry.name[: -len(".toml")]] = entry
    return dict(sorted(out.items()))


def list_scenes() -> list[tuple[str, str]]:
    """(name, description) of every built-in scene, sorted by name."""
    out = []
    for name, entry in _builtin_files().items():
        try:
            desc = tomllib.loads(entry.read_text(encoding="utf-8")).get("description", "")
        except tomllib.TOMLDecodeError:
            desc = "(invalid TOML)"
        out.append((name, desc if isinstance(desc, str) else ""))
    return out


def _parse_toml(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, ValueError, RecursionError) as exc:  # ValueError: an integer too long
        raise_problems(label, [("", f"invalid TOML: {str(exc)[:200]}")])
    raise AssertionError  # unreachable


def load_scene(name_or_path: str | os.PathLike[str], overrides: Sequence[str] = ()) -> Scene:
    """Load and validate a scene.

    ``name_or_path`` is a built-in scene name (see :func:`list_scenes`) or a
    path to a ``.toml`` file.  ``overrides`` are ``"dotted.key=value"``
    strings applied before validation (see :func:`parse_override`); setting
    ``physics.<effect>=false`` removes an effect and setting a key inside a
    missing table creates it.  Raises :class:`SceneError` on any problem.
    """
    builtins = _builtin_files()
    text_arg = os.fspath(name_or_path)
    looks_like_path = (
        isinstance(name_or_path, os.PathLike)
        or text_arg.endswith(".toml")
        or os.sep in text_arg
        or "/" in text_arg
    )
    available = ", ".join(builtins) or "(none)"
    if not looks_like_path and text_arg in builtins:
        label = f"scene '{text_arg}'"
        text = builtins[text_arg].read_text(encoding="utf-8")
        default_name, source = text_arg, f"builtin:{text_arg}"
    elif looks_like_path or os.path.isfile(text_arg):
        path = Path(text_arg)
        label = f"scene file '{text_arg}'"
        if not path.is_file():
            what = "is not a file" if path.exists() else "not found"
            raise SceneError(f"{label}: {what}; built-in scenes are: {available}", scene=label)
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError(f"{label}: cannot read: {exc}", scene=label) from None
        default_name, source = path.stem, str(path)
    else:
        label = f"scene '{text_arg}'"
        hint = suggest(text_arg, list(builtins))
        extra = f" (did you mean '{hint}'?)" if hint else ""
        raise SceneError(
            f"{label}: no such built-in scene{extra}; built-in scenes are: {available}"
            " (or give a path to a .toml file)",
            scene=label,
        )
    raw = _parse_toml(text, label)
    raw, paths = _with_overrides(raw, overrides, label)
    return _validate(raw, label, default_name, source, paths)
