"""The import graph is one-way: protocols at the bottom; sim_server and controller on top of it and
never of each other or of the command line; every command imported explicitly.

Read from the sources with :mod:`ast` (every ``import`` statement, module level or inside a
function), so a lazy import counts as much as a top-level one and nothing is executed.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("protocols", "sim_server", "controller", "shearloop")

#: package -> the project packages it may import
ALLOWED = {
    "protocols": {"protocols"},
    "sim_server": {"sim_server", "protocols"},
    "controller": {"controller", "protocols"},
    "shearloop": {"shearloop", "sim_server", "controller", "protocols"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    """Absolute names of the project modules (or packages) that ``path`` imports."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                stem = ".".join(base + ([node.module] if node.module else []))
            else:
                stem = node.module or ""
            found.add(stem)
            found.update(f"{stem}.{alias.name}" for alias in node.names)
    return {name for name in found if name.split(".")[0] in PACKAGES}


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def test_the_graph_reader_sees_relative_lazy_and_absolute_imports(tmp_path):
    # a module written like the project's own: a relative import, a lazy one, an absolute one
    names = imports_of(ROOT / "sim_server" / "command.py")
    assert "protocols.wire" in names and "protocols.peer_cli" in names  # top level, absolute
    assert "sim_server.service" in names  # lazy, relative, inside the command function


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_go_one_way(package):
    bad = [f"{p.relative_to(ROOT)} imports {name}"
           for p in _sources(package) for name in sorted(imports_of(p))
           if name.split(".")[0] not in ALLOWED[package]]
    assert not bad, "imports against the layout:\n" + "\n".join(bad)


def test_every_command_is_imported_explicitly_by_the_command_line():
    """``shearloop/cli.py`` names each module that has a ``register(subparsers)``, and loads
    nothing by a module-name string."""
    cli = ROOT / "shearloop" / "cli.py"
    source = cli.read_text(encoding="utf-8")
    assert "importlib" not in source and "__import__" not in source
    imported = imports_of(cli)
    registering = [_module_name(p) for pkg in PACKAGES for p in _sources(pkg)
                   if any(isinstance(n, ast.FunctionDef) and n.name == "register"
                          for n in ast.parse(p.read_text(encoding="utf-8")).body)]
    assert len(registering) >= 20  # the reader found the commands
    missing = [m for m in registering if m not in imported]
    assert not missing, f"commands the command line does not import: {missing}"


def test_zenoh_peer_arguments_are_declared_once():
    declared = [p.relative_to(ROOT) for pkg in PACKAGES for p in _sources(pkg)
                if '"--zenoh-config"' in p.read_text(encoding="utf-8")]
    assert [str(p) for p in declared] == ["protocols/peer_cli.py"]


def _readme_layout() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    assert block.strip()
    return block


def test_the_readme_layout_is_drawn_from_the_tree():
    """Every module of the four packages is named in the README's Layout block, and every file and
    folder the block names exists."""
    import re

    block = _readme_layout()
    words = set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", block))
    unnamed = [str(p.relative_to(ROOT)) for pkg in PACKAGES for p in _sources(pkg)
               if p.stem != "__init__" and p.stem not in words]
    assert not unnamed, f"modules missing from the README's Layout block: {unnamed}"
    tracked = {p.name for pkg in (*PACKAGES, "docker", "tests") for p in (ROOT / pkg).rglob("*.py")}
    named_files = set(re.findall(r"\b([A-Za-z_][A-Za-z0-9_]*\.py)\b", block))
    assert named_files and not named_files - tracked, f"the block names missing files: {named_files - tracked}"
    folders = re.findall(r"^ *([a-z_]+)/ ", block, flags=re.M)
    assert "bench" in folders and "kernels" in folders
    for folder in folders:
        assert (ROOT / folder).is_dir() or any((ROOT / pkg / folder).is_dir() for pkg in PACKAGES), folder


def test_the_command_line_starts_without_the_engine():
    """Building the whole parser (what ``shearloop --help`` does) imports no numba, scipy, Rerun or
    Zenoh: every command imports its heavy parts when it runs."""
    import subprocess
    import sys

    code = ("import sys; from shearloop import cli; cli.build_parser(); "
            "print(sorted(m for m in ('numba', 'scipy', 'rerun', 'zenoh', 'sim_server.engine') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
