"""Particle configurations on disk: shearloop's own text format and LF_DEM's text format.

A configuration is positions, radii, the box and the Lees-Edwards image shift. The shift matters:
a presheared state is periodic only under the shift it was sheared to, so dropping it would put
particles next to the y boundary on top of the wrong neighbours. Tangential spring histories,
velocities and the protocol phase are *not* stored (LF_DEM's text format has none either): a run
started from a file re-forms its contact springs within a strain of order the overlap (1e-2).

shearloop format (``format="shearloop"``), text, one header line per item, then one line per particle::

    # shearloop-configuration 1
    # n 40
    # box 7.61 7.61 7.61                  (Lx Ly Lz, units of a; y is the gradient direction)
    # shift 2.35 0.0                      (Lees-Edwards shift of the image at y + Ly: x, z)
    # strain 0.31 0.0                     (strain_xy strain_zy when written; informative)
    # phi 0.56                            (informative)
    # x y z radius
    1.234 5.678 0.123 1.0
    ...

LF_DEM format (``format="lfdem"``; ryseto/LF_DEM ``Simulation::importConfiguration``): two header
lines, names then values, e.g. ``# np1 np2 vf lx ly lz vf1 vf2 disp`` and ``# 29 11 0.56 ...``
(newer files write ``dispx dispy``, some ``np`` first: the header is read by name), then one
``x y z radius`` line per particle. LF_DEM's gradient direction is **z** and its vorticity
direction y; ours are y and z. Reading maps LF_DEM ``(x, y, z) -> (x, z, y)`` for positions and box
(``Lx, Ly, Lz`` of ours = ``lx, lz, ly`` of LF_DEM), and its shear displacement ``(dispx, dispy)``
(the shift of the image at z + lz along x and along its y) to our shift ``(x, z)``; writing does
the inverse. The swap is a reflection; the model has no handedness, and every physical direction
keeps its role. LF_DEM writes centred boxes (``[-L/2, L/2)``) in some tools and ``[0, L)`` in
others: positions are wrapped into ``[0, L)`` through the Lees-Edwards boundaries either way.
A file's ``disp`` (old header) is taken as ``dispx``. 2D files (``ly = 0``) are rejected.

Public API: :class:`Configuration`, :func:`read_configuration`, :func:`write_configuration`,
:func:`load_initial_configuration` (``-> (positions, radii, box)`` with the shift attached),
:func:`configuration_from_engine`, :func:`apply_configuration_shift`, :func:`engine_from_file`.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .geometry import wrap_positions_np

__all__ = [
    "ConfigError",
    "FORMATS",
    "Configuration",
    "InitialConfiguration",
    "detect_format",
    "read_configuration",
    "write_configuration",
    "load_initial_configuration",
    "configuration_from_engine",
    "apply_configuration_shift",
    "engine_from_file",
    "lfdem_to_shearloop",
    "shearloop_to_lfdem",
    "check_configuration",
    "MAX_OVERLAP",
    "PHI_MAX_FILE",
]

FORMATS = ("shearloop", "lfdem")
_MAGIC = "shearloop-configuration"


class ConfigError(ValueError):
    """A configuration file cannot be read or written; the message names the file and the problem."""


@dataclass
class Configuration:
    """Positions (n, 3), radii (n,), box (3,) and Lees-Edwards shift (2,) in shearloop's axes.

    Axes: x flow, y gradient, z vorticity; lengths in the small radius a. ``shift`` is the offset
    ``(x, z)`` of the image box at y + Ly; ``strain`` the strains when written (informative only).
    """

    positions: np.ndarray
    radii: np.ndarray
    box: np.ndarray
    shift: np.ndarray = field(default_factory=lambda: np.zeros(2))
    strain: tuple[float, float] | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.positions = np.array(self.positions, dtype=np.float64).reshape(-1, 3)
        self.radii = np.array(self.radii, dtype=np.float64).reshape(-1)
        self.box = np.array(self.box, dtype=np.float64).reshape(3)
        self.shift = np.array(self.shift, dtype=np.float64).reshape(2)
        n = self.positions.shape[0]
        if self.radii.shape != (n,):
            raise ConfigError(f"{n} positions but {self.radii.size} radii")
        if not (np.all(np.isfinite(self.positions)) and np.all(np.isfinite(self.radii))
                and np.all(np.isfinite(self.box)) and np.all(np.isfinite(self.shift))):
            raise ConfigError("non-finite number in positions, radii, box or shift")
        if np.any(self.box <= 0):
            raise ConfigError(f"box lengths must be > 0, got {self.box.tolist()}")
        if np.any(self.radii <= 0):
            raise ConfigError("radii must be > 0")
        # canonical shift in [0, L) and positions in [0, L) under that shift
        self.shift = np.array([np.mod(self.shift[0], self.box[0]), np.mod(self.shift[1], self.box[2])])
        self.positions = wrap_positions_np(self.positions, self.box, self.shift)

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def phi(self) -> float:
        """Solid volume fraction."""
        return float((4.0 / 3.0) * math.pi * np.sum(self.radii**3) / np.prod(self.box))


class InitialConfiguration(tuple):
    """``(positions, radii, box)`` as a tuple, with the Lees-Edwards ``shift`` and the source attached."""

    shift: np.ndarray
    config: Configuration

    def __new__(cls, config: Configuration):
        self = super().__new__(cls, (config.positions, config.radii, config.box))
        self.shift = config.shift
        self.config = config
        return self


# ---------------------------------------------------------------------------------------------
# axis conversion
# ---------------------------------------------------------------------------------------------

def lfdem_to_shearloop(xyz) -> np.ndarray:
    """LF_DEM ``(x, y, z)`` (z gradient) -> shearloop ``(x, y, z)`` (y gradient): swap y and z."""
    a = np.array(xyz, dtype=np.float64)
    return a[..., [0, 2, 1]]


def shearloop_to_lfdem(xyz) -> np.ndarray:
    """Inverse of :func:`lfdem_to_shearloop` (the same swap)."""
    a = np.array(xyz, dtype=np.float64)
    return a[..., [0, 2, 1]]


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------

def detect_format(path: str | os.PathLike[str]) -> str:
    """``"shearloop"`` if the first line carries the shearloop marker, ``"lfdem"`` for an LF_DEM
    header (``# ... lx ly lz ...``); ConfigError otherwise."""
    p = Path(path)
    try:
        with open(p, encoding="utf-8") as fh:
            first = fh.readline()
    except OSError as exc:
        raise ConfigError(f"configuration '{p}': cannot read: {exc.strerror or exc}") from None
    if _MAGIC in first:
        return "shearloop"
    names = first.lstrip("#").split()
    if first.startswith("#") and {"lx", "ly", "lz"} <= set(names):
        return "lfdem"
    raise ConfigError(f"configuration '{p}': unknown format (first line {first.strip()[:60]!r}); expected a "
                      f"'# {_MAGIC}' header or LF_DEM's '# np1 np2 vf lx ly lz ...' header")


def _particles(lines: list[str], path: Path, first_line: int) -> tuple[np.ndarray, np.ndarray]:
    rows = []
    for k, line in enumerate(lines):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.split()
        if len(parts) < 4:
            raise ConfigError(f"configuration '{path}', line {first_line + k}: expected 'x y z radius', "
                              f"got {text[:60]!r}")
        try:
            rows.append([float(v) for v in parts[:4]])
        except ValueError:
            raise ConfigError(f"configuration '{path}', line {first_line + k}: not a number in {text[:60]!r}") from None
    if not rows:
        raise ConfigError(f"configuration '{path}': no particles")
    a = np.array(rows)
    return a[:, :3], a[:, 3]


def _read_shearloop(path: Path) -> Configuration:
    lines = path.read_text(encoding="utf-8").splitlines()
    meta: dict[str, list[str]] = {}
    body_start = 0
    for k, line in enumerate(lines):
        if not line.startswith("#"):
            body_start = k
            break
        parts = line.lstrip("#").split()
        if parts:
            meta[parts[0]] = parts[1:]
    else:
        body_start = len(lines)

    def floats(key: str, count: int, default=None) -> list[float]:
        if key not in meta:
            if default is not None:
                return default
            raise ConfigError(f"configuration '{path}': header line '# {key} ...' is missing")
        try:
            vals = [float(v) for v in meta[key]]
        except ValueError:
            raise ConfigError(f"configuration '{path}': '# {key}' must hold numbers, got {meta[key]}") from None
        if len(vals) != count:
            raise ConfigError(f"configuration '{path}': '# {key}' needs {count} numbers, got {len(vals)}")
        return vals

    box = floats("box", 3)
    shift = floats("shift", 2, [0.0, 0.0])
    strain = floats("strain", 2, [math.nan, math.nan])
    pos, radii = _particles(lines[body_start:], path, body_start + 1)
    if "n" in meta:
        n = int(float(meta["n"][0]))
        if n != pos.shape[0]:
            raise ConfigError(f"configuration '{path}': header says n = {n} but {pos.shape[0]} particles follow")
    cfg = Configuration(pos, radii, box, shift,
                        strain=None if math.isnan(strain[0]) else (strain[0], strain[1]),
                        meta={k: " ".join(v) for k, v in meta.items()})
    return cfg


def _read_lfdem(path: Path) -> Configuration:
    lines = path.read_text(encoding="utf-8").splitlines()
    if len(lines) < 3 or not lines[0].startswith("#") or not lines[1].startswith("#"):
        raise ConfigError(f"configuration '{path}': an LF_DEM file starts with two '#' header lines "
                          "(names, then values)")
    names = lines[0].lstrip("#").split()
    values = lines[1].lstrip("#").split()
    meta = dict(zip(names, values))

    def num(key: str, default: float | None = None) -> float:
        if key not in meta:
            if default is not None:
                return default
            raise ConfigError(f"configuration '{path}': LF_DEM header has no '{key}' (names: {' '.join(names)})")
        try:
            return float(meta[key])
        except ValueError:
            raise ConfigError(f"configuration '{path}': LF_DEM header '{key}' = {meta[key]!r} is not a number") from None

    lx, ly, lz = num("lx"), num("ly"), num("lz")
    if ly == 0:
        raise ConfigError(f"configuration '{path}': 2D LF_DEM configuration (ly = 0); shearloop is 3D only")
    dispx = num("dispx", num("disp", 0.0))
    dispy = num("dispy", 0.0)
    pos_lf, radii = _particles(lines[2:], path, 3)
    declared = None
    if "np1" in meta and "np2" in meta:
        declared = int(num("np1")) + int(num("np2"))
    elif "np" in meta:
        declared = int(num("np"))
    if declared is not None and declared != pos_lf.shape[0]:
        raise ConfigError(f"configuration '{path}': header declares {declared} particles but "
                          f"{pos_lf.shape[0]} follow")
    box = lfdem_to_shearloop([lx, ly, lz])
    return Configuration(lfdem_to_shearloop(pos_lf), radii, box, [dispx, dispy], meta=dict(meta))


def read_configuration(path: str | os.PathLike[str], format: str | None = None) -> Configuration:
    """Read a configuration file (format detected from its header unless given)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"configuration '{p}': {'is not a file' if p.exists() else 'not found'}")
    try:
        fmt = format or detect_format(p)
        if fmt not in FORMATS:
            raise ConfigError(f"unknown configuration format {fmt!r}; use one of {', '.join(FORMATS)}")
        cfg = _read_shearloop(p) if fmt == "shearloop" else _read_lfdem(p)
    except UnicodeDecodeError:
        raise ConfigError(f"configuration '{p}': not a text file") from None
    except (ConfigError, ValueError, OverflowError, MemoryError) as e:  # every error names the file
        text = str(e)
        raise ConfigError(text if f"'{p}'" in text else f"configuration '{p}': {text[:300]}") from None
    return cfg


MAX_OVERLAP = 0.2
"""Largest overlap of two particles in a configuration file, as a fraction of the smaller radius
(presheared states with soft contacts reach a few %; coincident particles would make the
lubrication kernel divide by zero)."""

PHI_MAX_FILE = 0.74
"""Largest volume fraction a file may imply (spheres cannot fill more space: 0.7405)."""


def check_configuration(cfg: Configuration, path: str | os.PathLike[str] = "") -> None:
    """Raise :class:`ConfigError` naming the file if ``cfg`` cannot start a run: fewer than 2
    particles, a volume fraction above :data:`PHI_MAX_FILE`, a particle not smaller than half the
    box, or two particles overlapping by more than :data:`MAX_OVERLAP` of the smaller radius."""
    from .geometry import minimum_image_np
    from .neighbours import find_pairs

    where = f"configuration '{path}'"
    if cfg.n < 2:
        raise ConfigError(f"{where}: {cfg.n} particle(s); a run needs n >= 2")
    if cfg.phi > PHI_MAX_FILE:
        raise ConfigError(f"{where}: the particles fill a volume fraction of {cfg.phi:.4g} of the box "
                          f"{cfg.box.tolist()}, above {PHI_MAX_FILE} (impossible without large overlaps)")
    if 2.0 * cfg.radii.max() > cfg.box.min():
        raise ConfigError(f"{where}: the largest radius {cfg.radii.max():.4g} is more than half the smallest box "
                          f"edge {cfg.box.min():.4g}")
    pi, pj = find_pairs(cfg.positions, cfg.radii, cfg.box, cfg.shift, 1.0, 0.0)
    if pi.size:
        d = minimum_image_np(cfg.positions[pj] - cfg.positions[pi], cfg.box, cfg.shift)
        r = np.sqrt(np.einsum("ij,ij->i", d, d))
        rel = (cfg.radii[pi] + cfg.radii[pj] - r) / np.minimum(cfg.radii[pi], cfg.radii[pj])
        k = int(np.argmax(rel))
        if rel[k] > MAX_OVERLAP:
            what = "coincide" if r[k] < 1e-9 else f"overlap by {rel[k]:.3g} of the smaller radius"
            raise ConfigError(f"{where}: particles {int(pi[k])} and {int(pj[k])} {what} (at most {MAX_OVERLAP} "
                              f"allowed; {int(np.sum(rel > MAX_OVERLAP))} pair(s) over it)")


def load_initial_configuration(path: str | os.PathLike[str]) -> InitialConfiguration:
    """``(positions, radii, box)`` of a configuration file, for ``shearloop simulate --init``.

    The returned tuple also carries ``.shift`` (the Lees-Edwards shift the state was sheared to);
    pass it on with :func:`apply_configuration_shift` (or use :func:`engine_from_file`), or the
    particles next to the y boundary meet the wrong images.
    """
    cfg = read_configuration(path)
    check_configuration(cfg, path)
    return InitialConfiguration(cfg)


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------

def _fmt(x: float) -> str:
    return repr(float(x))


def write_configuration(path: str | os.PathLike[str], config: Configuration, format: str = "shearloop") -> Path:
    """Write ``config`` as ``format`` (``"shearloop"`` or ``"lfdem"``); floats round-trip exactly."""
    if format not in FORMATS:
        raise ConfigError(f"unknown configuration format {format!r}; use one of {', '.join(FORMATS)}")
    p = Path(path)
    c = config
    lines: list[str] = []
    if format == "shearloop":
        lines.append(f"# {_MAGIC} 1")
        lines.append(f"# n {c.n}")
        lines.append("# box " + " ".join(_fmt(v) for v in c.box))
        lines.append("# shift " + " ".join(_fmt(v) for v in c.shift))
        if c.strain is not None:
            lines.append("# strain " + " ".join(_fmt(v) for v in c.strain))
        lines.append(f"# phi {c.phi:.6f}")
        for key in ("scene", "source"):
            if key in c.meta:
                lines.append(f"# {key} {c.meta[key]}")
        lines.append("# x y z radius")
        body = c.positions
    else:
        small = float(c.radii.min())
        is1 = np.isclose(c.radii, small)
        vol = np.prod(c.box)
        vf1 = float((4.0 / 3.0) * math.pi * np.sum(c.radii[is1] ** 3) / vol)
        vf2 = float((4.0 / 3.0) * math.pi * np.sum(c.radii[~is1] ** 3) / vol)
        lx, ly, lz = shearloop_to_lfdem(c.box)
        lines.append("# np1 np2 vf lx ly lz vf1 vf2 dispx dispy")
        lines.append("# " + " ".join([str(int(is1.sum())), str(int((~is1).sum())), _fmt(vf1 + vf2),
                                      _fmt(lx), _fmt(ly), _fmt(lz), _fmt(vf1), _fmt(vf2),
                                      _fmt(c.shift[0]), _fmt(c.shift[1])]))
        body = shearloop_to_lfdem(c.positions)
    for (x, y, z), a in zip(body, c.radii):
        lines.append(f"{_fmt(x)} {_fmt(y)} {_fmt(z)} {_fmt(a)}")
    try:
        p.write_text("\n".join(lines) + "\n", encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"configuration '{p}': cannot write: {exc.strerror or exc}") from None
    return p


# ---------------------------------------------------------------------------------------------
# engines
# ---------------------------------------------------------------------------------------------

def configuration_from_engine(engine, **meta) -> Configuration:
    """The engine's current state as a :class:`Configuration` (positions, radii, box, LE shift)."""
    return Configuration(engine.pos.copy(), engine.radii.copy(), engine.box.copy(), engine.shift.copy(),
                         strain=(float(engine.strain_xy), float(engine.strain_zy)),
                         meta={k: str(v) for k, v in meta.items()})


def apply_configuration_shift(engine, shift) -> None:
    """Give ``engine`` the Lees-Edwards shift of a loaded configuration.

    The engine derives its shift from its strains (``shift = strain * Ly mod L``), so the strains
    are set to ``shift / Ly``; runs measure strain differences, so this offset is harmless.
    Call it before the first step (the pair list is built at the first step).
    """
    ly = float(engine.box[1])
    engine.strain_xy = float(shift[0]) / ly
    engine.strain_zy = float(shift[1]) / ly
    if not np.allclose(engine.shift, np.mod(np.asarray(shift, float), engine.box[[0, 2]]), rtol=0, atol=1e-9):
        raise ConfigError("could not reproduce the configuration's Lees-Edwards shift")  # pragma: no cover


def engine_from_file(scene, path: str | os.PathLike[str]):
    """An engine for ``scene`` started from the configuration in ``path`` (shift included).

    The file's particle number and volume fraction replace the scene's ``system.n`` and
    ``system.phi`` (the packing step is skipped); everything else comes from the scene. The file
    must pass :func:`check_configuration` (n >= 2, plausible volume fraction, no large overlaps).
    """
    from .simulation import build_engine

    cfg = read_configuration(path)
    check_configuration(cfg, path)
    engine = build_engine(scene, cfg.positions, cfg.radii, cfg.box)
    apply_configuration_shift(engine, cfg.shift)
    return engine
