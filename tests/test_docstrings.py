"""Docstrings name only what exists: every module path a docstring names (``jaxsim.engine.plan``,
``jaxsim.model.loop.run``, ``jaxsim/model/params.py``, ``docs/files.md``) resolves to a module
or file of the repository, and a dotted name's first attribute to a name its module defines."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted([*ROOT.glob("jaxsim/**/*.py"), *ROOT.glob("tests/*.py"),
                  *ROOT.glob("benchmarks/*.py")])
DOTTED = re.compile(r"(?<![\w.])jaxsim(?:\.\w+)+")
SLASHED = re.compile(r"(?<![\w./-])((?:jaxsim|tests|benchmarks|docs|studies)/[\w/.-]*\w)")


def docstrings(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            text = ast.get_docstring(node, clean=False)
            if text:
                yield text


def module_file(parts: list[str]) -> Path | None:
    base = ROOT.joinpath(*parts)
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


def top_level_names(path: Path) -> set[str]:
    """What a module defines at its top: functions, classes, assignments, imports, its
    ``__all__`` (names a package loads lazily) and, for a package, its submodules."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for t in targets:
                names |= {n.id for n in ast.walk(t) if isinstance(n, ast.Name)}
            if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
                names |= {e.value for e in ast.walk(node.value) if isinstance(e, ast.Constant)}
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names |= {(a.asname or a.name).split(".")[0] for a in node.names}
    if path.name == "__init__.py":
        names |= {p.stem for p in path.parent.glob("*.py")}
        names |= {p.parent.name for p in path.parent.glob("*/__init__.py")}
    return names


def resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for n in range(len(parts), 0, -1):
        path = module_file(parts[:n])
        if path is not None:
            rest = parts[n:]
            return not rest or rest[0] in top_level_names(path)
    return False


def test_every_module_path_a_docstring_names_exists():
    stale = []
    for path in SOURCES:
        for text in docstrings(path):
            for name in DOTTED.findall(text):
                if not resolves(name):
                    stale.append(f"{path.relative_to(ROOT)}: {name}")
            for name in SLASHED.findall(text):
                if not (ROOT / name).exists():
                    stale.append(f"{path.relative_to(ROOT)}: {name}")
    assert not stale, stale


def test_the_check_catches_a_stale_name():
    assert resolves("jaxsim.engine.plan") and resolves("jaxsim.model.loop.run")
    assert resolves("jaxsim.sweep") and resolves("jaxsim.errors.JaxsimError")
    assert not resolves("jaxsim.theory") and not resolves("jaxsim.engine.plan.no_such")
