"""The shape of the package: wings imported one way, no import circle, no reaching into
another module's private names, and an import that changes nothing global."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "jaxsim"

# What each wing may import from jaxsim (besides itself): apps → api, analysis → engine → model.
ALLOWED = {
    "model": {"errors", "version"},
    "engine": {"errors", "version", "model"},
    "analysis": {"errors", "version", "model", "engine"},
    "api": {"errors", "version", "model", "engine"},
    "cli": {"errors", "version", "model", "engine", "analysis", "bench", "api"},
    "bench": {"errors", "version", "model", "engine"},
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if is_pkg else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(modules: dict[str, Path]) -> dict[str, set[tuple[str, str | None]]]:
    """module → {(imported jaxsim module, imported name or None)}, at any depth of the file."""
    graph = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {(a.name, None) for a in node.names if a.name.startswith("jaxsim")}
            elif isinstance(node, ast.ImportFrom):
                target = _resolve(name, is_pkg, node)
                if not target.startswith("jaxsim"):
                    continue
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    found.add((sub, None) if sub in modules else (target, a.name))
        graph[name] = found
    return graph


def _wing(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_wings_import_one_way():
    modules = _modules()
    bad = []
    for name, imports in _imports(modules).items():
        wing = _wing(name)
        if wing not in ALLOWED:
            continue
        for target, _ in imports:
            other = _wing(target)
            if other and other != wing and other not in ALLOWED[wing]:
                bad.append(f"{name} imports {target}")
    assert not bad, bad
    assert set(ALLOWED) <= {_wing(m) for m in modules}


def test_no_import_circle():
    modules = _modules()
    graph = {m: {t for t, _ in deps if t in modules and t != m}
             for m, deps in _imports(modules).items()}
    # a package's __init__ is not a dependency of its own modules
    graph = {m: {t for t in deps if not m.startswith(t + ".")} for m, deps in graph.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in graph[m]:
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " → ".join(stack[stack.index(t):] + [t]))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m)


def test_no_module_uses_another_modules_private_names():
    modules = _modules()
    bad = [f"{m} imports {t}.{n}" for m, deps in _imports(modules).items()
           for t, n in deps if n and n.startswith("_") and n != "__version__"]
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        aliases = {a.asname or a.name for node in ast.walk(tree)
                   if isinstance(node, ast.ImportFrom) and (node.level or
                                                           (node.module or "").startswith("jaxsim"))
                   for a in node.names}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                bad.append(f"{name} uses {node.value.id}.{node.attr}")
    assert not bad, bad


def _fresh(code: str, **env) -> dict:
    e = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64")}
    e.update(env)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=e,
                       cwd=PACKAGE.parent, timeout=300)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_importing_jaxsim_changes_nothing_global():
    r = _fresh("import json, os, sys, jaxsim, jaxsim.cli, jaxsim.engine.sweep, "
               "jaxsim.analysis.plots\n"
               "import jax\n"
               "print(json.dumps({'xla': os.environ.get('XLA_FLAGS'), "
               "'x64': bool(jax.config.jax_enable_x64), 'devices': len(jax.devices())}))")
    assert r == {"xla": None, "x64": False, "devices": 1}


def test_the_command_line_takes_the_signals_before_numpy_is_imported():
    """``jaxsim`` (the entry point jaxsim.cli:run) and ``python -m jaxsim`` import jaxsim.cli
    before run() installs the signal handling: that import must load only the standard
    library, or a Ctrl-C during NumPy's import ends in a KeyboardInterrupt traceback."""
    r = _fresh("import json, sys, jaxsim.cli, jaxsim.cli.guard\n"
               "heavy = sorted(m for m in ('numpy', 'jax', 'scipy', 'h5py', 'matplotlib')\n"
               "               if m in sys.modules)\n"
               "print(json.dumps(heavy))")
    assert r == []


@pytest.mark.slow
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_a_library_user_runs_either_dtype_without_a_global_switch(dtype):
    """float64 comes from the engine's own x64 context, not from the user's session."""
    code = f"""
import json, jax, numpy as np
from jaxsim.engine import record
from jaxsim.model import params
out, series = record.simulate(params.resolve({{"duration": 0.2, "dtype": "{dtype}"}}), 10)
print(json.dumps({{"dtype": str(series["x"].dtype), "x64": bool(jax.config.jax_enable_x64),
                   "finite": bool(np.isfinite(series["x"]).all())}}))
"""
    assert _fresh(code) == {"dtype": dtype, "x64": False, "finite": True}


def test_configure_cpu_devices_gives_one_device_per_core_and_respects_xla_flags():
    code = ("import json, jaxsim, jax; jaxsim.configure_cpu_devices(); "
            "print(json.dumps(len(jax.devices())))")
    assert _fresh(code) == max(len(os.sched_getaffinity(0)), 1)
    assert _fresh(code, XLA_FLAGS="--xla_force_host_platform_device_count=3") == 3


def test_the_installed_package_holds_every_wing():
    """pyproject's package list covers every sub-package (a plain `packages = ["jaxsim"]`
    installs the top level alone, and only an editable install would notice nothing)."""
    import fnmatch
    import tomllib

    conf = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["tool"]["setuptools"]
    include = conf["packages"]["find"]["include"]
    for init in PACKAGE.rglob("__init__.py"):
        name = ".".join(init.parent.relative_to(PACKAGE.parent).parts)
        assert any(fnmatch.fnmatch(name, pat) for pat in include), name


def test_blocks_compile_with_the_cpu_option_and_without_it_where_xla_refuses_it(monkeypatch):
    """devices.compiler_options probes XLA once: on CPU it passes the copy-insertion option
    (which only removes copies, so the numbers are the same bits either way); an option this
    jaxlib does not know is refused with an error, not an abort, and the engine then
    compiles without options."""
    from jaxsim.engine import devices

    devices.compiler_options.cache_clear()
    try:
        assert devices.compiler_options() == devices._CPU_OPTIONS
        monkeypatch.setattr(devices, "_CPU_OPTIONS", {"xla_cpu_no_such_option_here": True})
        devices.compiler_options.cache_clear()
        assert devices.compiler_options() == {}
    finally:
        devices.compiler_options.cache_clear()
