"""Configuration files on the command line: ``shearloop export-config`` and ``simulate --init``.

::

    shearloop export-config SCENE --out FILE [--format shearloop|lfdem] [--set KEY=VALUE ...]
                            [--strain S] [--init FILE] [--quiet]

``export-config`` builds the scene's packing (or reads ``--init``), shears it by the scene's
``run.preshear`` (steady shear; ``--set run.preshear=0`` for the bare packing) and then by ``--strain``
strain units of the scene's protocol (default 0), and writes the final configuration, Lees-Edwards
shift included. ``--format`` defaults to ``lfdem`` for a ``.dat`` file and ``shearloop`` otherwise.
Formats: :mod:`sim_server.config_io`.

For ``shearloop simulate --init FILE`` (wired in ``shearloop/simulate.py``): :func:`add_init_option` adds
the option and :func:`load_initial_configuration` / :func:`engine_for` load the file.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

from .args import nonneg_float

__all__ = ["register", "cmd_export_config", "add_init_option", "engine_for",
           "format_for"]


def format_for(path: str, explicit: str | None = None) -> str:
    """The configuration format to write: ``explicit``, else ``lfdem`` for ``.dat`` and ``shearloop`` otherwise."""
    if explicit:
        return explicit
    return "lfdem" if Path(path).suffix.lower() == ".dat" else "shearloop"


def engine_for(scene, init: str | None = None):
    """Engine for ``scene``: from the configuration file ``init`` (shift included) or a fresh packing."""
    from sim_server.config_io import engine_from_file
    from sim_server.simulation import build_engine

    return engine_from_file(scene, init) if init else build_engine(scene)


def add_init_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--init FILE`` to a ``simulate`` parser."""
    parser.add_argument("--init", metavar="FILE",
                        help="start from this configuration (shearloop's format or LF_DEM's text format, "
                             "detected from the header) instead of a fresh packing; its N and phi replace "
                             "the scene's")


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``export-config`` to an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "export-config", help="write a (presheared) configuration file",
        description="Build SCENE's packing (or read --init), shear it by run.preshear and then --strain of "
                    "the scene's protocol, and write the configuration (shearloop or LF_DEM text format).")
    p.add_argument("scene", metavar="SCENE", help="built-in scene name or .toml file")
    p.add_argument("--out", required=True, metavar="FILE", help="configuration file to write")
    p.add_argument("--format", choices=("shearloop", "lfdem"),
                   help="file format (default: lfdem for .dat, shearloop otherwise)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override (repeatable), e.g. --set run.preshear=0 for the bare packing")
    p.add_argument("--strain", type=nonneg_float, default=0.0, metavar="S",
                   help="protocol strain after the preshear (default 0)")
    p.add_argument("--init", metavar="FILE", help="start from this configuration instead of a packing")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(func=cmd_export_config)
    return p


def cmd_export_config(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    from sim_server.config_io import ConfigError, configuration_from_engine, write_configuration
    from sim_server.scene import SceneError, load_scene
    from sim_server.simulation import run_windows
    from .output import OutputError, check_writable
    from .runner import run_preshear

    out = out or sys.stdout
    err = err or sys.stderr
    try:
        check_writable(args.out, "--out")
        scene = load_scene(args.scene, list(args.overrides))
        engine = engine_for(scene, args.init)
        run_preshear(engine, scene)
        rate = float(scene.protocol.params["rate"])
        if args.strain > 0:
            run_windows(engine, args.strain / rate, scene.run.sample_every / rate)
        fmt = format_for(args.out, args.format)
        cfg = configuration_from_engine(engine, scene=scene.name)
        write_configuration(args.out, cfg, fmt)
    except (SceneError, ConfigError, OutputError, RuntimeError) as exc:
        print(f"shearloop: error: {exc}", file=err)
        return 2
    if not args.quiet:
        print(f"wrote {args.out} ({fmt} format): N = {cfg.n}, phi = {cfg.phi:.4f}, box = "
              f"{' x '.join(f'{v:.4g}' for v in cfg.box)}, Lees-Edwards shift = ({cfg.shift[0]:.4g}, "
              f"{cfg.shift[1]:.4g}) after preshear {scene.run.preshear:g} and protocol strain {args.strain:g}",
              file=out)
    return 0
