"""The package as a whole: importing it changes no process state silently, its modules import
without a cycle, and the README's map of the package names every module and folder there is."""

from __future__ import annotations

import ast
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ddid_jax"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _module_level_imports(path: Path, name: str, modules: dict[str, Path]) -> set[str]:
    """Modules of the package imported when ``name`` is imported (module level, not in functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    is_pkg = path.name == "__init__.py"
    out: set[str] = set()

    def visit(nodes):
        for node in nodes:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if isinstance(node, ast.ClassDef):
                    visit(node.body)
                continue
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] == "ddid_jax":
                        out.add(a.name)
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    pkg = name if is_pkg else name.rsplit(".", 1)[0]
                    for _ in range(node.level - 1):
                        pkg = pkg.rsplit(".", 1)[0]
                    base = f"{pkg}.{base}" if base else pkg
                if base.split(".")[0] != "ddid_jax":
                    continue
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    out.add(sub if sub in modules else base)
            for field in ("body", "orelse", "finalbody", "handlers"):
                visit(getattr(node, field, []) or [])

    visit(tree.body)
    return {m for m in out if m in modules and m != name}


def test_no_import_cycle():
    modules = _modules()
    graph = {n: _module_level_imports(p, n, modules) for n, p in modules.items()}
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def dfs(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(graph[n]):
            if state.get(m) == 1:
                cycles.append(stack[stack.index(m):] + [m])
            elif m not in state:
                dfs(m)
        stack.pop()
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            dfs(n)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles[:5])


def test_import_changes_no_process_state():
    code = (
        "import os, json\n"
        "before = sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else None\n"
        "import ddid_jax, jax\n"
        "after = sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else None\n"
        "print(json.dumps({'xla': os.environ.get('XLA_FLAGS'), 'same_cores': before == after,\n"
        "                  'x64': bool(jax.config.jax_enable_x64), 'cache': jax.config.jax_compilation_cache_dir}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_COMPILATION_CACHE_DIR")}
    env["PYTEST_XDIST_WORKER"] = "gw1"  # even as a test worker, importing pins nothing
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True)

    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["xla"] is None
    assert got["same_cores"]
    assert got["x64"]  # the one documented default
    assert got["cache"] is None


def test_configure_sets_flags_and_float64_switch():
    code = (
        "import os, json, ddid_jax, jax\n"
        "done = ddid_jax.configure(cache_dir='off')\n"
        "print(json.dumps({'xla': os.environ.get('XLA_FLAGS', '')}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300, check=True)
    flags = out.stdout.strip().splitlines()[-1]
    assert "xla_cpu_enable_concurrency_optimized_scheduler=false" in flags
    assert "xla_cpu_multi_thread_eigen=false" in flags
    # float64 off: a solver says so in one sentence instead of computing in float32
    code = (
        "import ddid_jax\n"
        "try:\n    ddid_jax.require_x64('solve_clip')\nexcept ddid_jax.InputError as e:\n    print('ERR', e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], env={**env, "DDID_JAX_X64": "0"}, capture_output=True,
                         text=True, timeout=300, check=True)
    assert "ERR solve_clip needs float64" in out.stdout


def test_release_compiled_drops_compiled_programs():
    """The guard against the kernel's memory-map limit frees the maps of compiled programs."""
    code = (
        "import json, jax, jax.numpy as jnp\n"
        "from ddid_jax.config import code_maps, release_compiled\n"
        "if code_maps() is None:\n    print(json.dumps(None)); raise SystemExit\n"
        "keep = [jax.jit(lambda x, k=k: jnp.sin(x) * k) for k in range(150)]\n"
        "for k, f in enumerate(keep):\n    f(jnp.ones(k + 1)).block_until_ready()\n"
        "before = code_maps()[0]\n"
        "low = release_compiled(1.0)\n"
        "done = release_compiled(0.0)\n"
        "after = code_maps()[0]\n"
        "again = float(keep[3](jnp.ones(4))[1])\n"
        "print(json.dumps({'before': before, 'after': after, 'low': low, 'done': done, 'again': again}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    if got is None:
        pytest.skip("no /proc/self/maps on this system")
    assert not got["low"] and got["done"]
    assert got["before"] - got["after"] > 300  # about six maps a program
    assert abs(got["again"] - 3 * np.sin(1.0)) < 1e-6  # a dropped program still runs


def _readme_map() -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index("## Map of the package")
    end = text.find("\n## ", start + 10)
    return text[start : end if end > 0 else None]


def _map_paths(table: str) -> set[str]:
    """Paths the map names: a cell's first path, and its bare siblings (``knn.py``, ``pca.py``)."""
    named: set[str] = set()
    for line in table.splitlines():
        if not line.startswith("| `"):
            continue
        cell = line.split("|")[1]
        folder = None
        for tok in re.findall(r"`([^`]+)`", cell):
            if "/" in tok:
                named.add(tok)
                folder = tok.rsplit("/", 1)[0]
            elif folder and re.fullmatch(r"[\w.]+\.\w+", tok):
                named.add(f"{folder}/{tok}")
    return named


def test_readme_map_matches_the_folders():
    named = _map_paths(_readme_map())
    missing = sorted(p for p in named if not (ROOT / p.rstrip("/")).exists())
    assert not missing, f"the README's map names paths that do not exist: {missing}"
    folders = {p.rsplit("/", 1)[0] for p in named}
    unnamed = []
    for p in sorted(PKG.rglob("*.py")):
        rel = p.relative_to(ROOT).as_posix()
        if p.name == "__init__.py":  # a package is on the map when its folder is
            if p.parent == PKG or p.parent.relative_to(ROOT).as_posix() in folders:
                continue
        if rel not in named:
            unnamed.append(rel)
    assert not unnamed, f"modules the README's map does not name: {unnamed}"
    subpackages = sorted(d.relative_to(ROOT).as_posix() for d in PKG.iterdir()
                         if d.is_dir() and (d / "__init__.py").exists())
    assert not [d for d in subpackages if d not in folders], "a subpackage missing from the map"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def test_console_script_passes_exit_codes_and_flushes(tmp_path):
    """``python -m ddid_jax.cli`` (the ``ddid`` script's ``run``) ends with main's exit status and
    its output flushed, though it skips the interpreter's teardown: 0 and the usage for
    ``--help``, 2 and one error line for a bad call, and nothing written."""
    env = {**os.environ, "DDID_JAX_CACHE": str(tmp_path / "xla")}
    ok = subprocess.run([sys.executable, "-m", "ddid_jax.cli", "--help"], capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0 and ok.stdout.startswith("usage: ddid"), ok.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "ddid_jax.cli", "estimate", "--model", "skeleton44", "--kinematics", str(tmp_path / "none.mot"),
         "--out", str(tmp_path / "r.h5")], capture_output=True, text=True, env=env, timeout=120,
    )
    assert bad.returncode == 2
    lines = [line for line in bad.stderr.splitlines() if line.startswith("ddid: error:")]
    assert len(lines) == 1 and "--height" in lines[0] and "Traceback" not in bad.stderr, bad.stderr
    assert not (tmp_path / "r.h5").exists()


def test_every_top_level_name_is_documented_with_its_arguments():
    """Issue 19: each public name of ``ddid_jax`` has a docstring, and each public function's
    docstring names every one of its parameters (with its shape and unit, by the convention of
    the package's docstrings)."""
    import inspect

    import ddid_jax

    problems = []
    for name in ddid_jax.__all__:
        obj = getattr(ddid_jax, name)
        doc = inspect.getdoc(obj) or ""
        if len(doc) < 40:
            problems.append(f"{name}: docstring of {len(doc)} characters")
            continue
        if callable(obj) and not inspect.isclass(obj):
            try:
                params = list(inspect.signature(obj).parameters)
            except (TypeError, ValueError):
                params = []
            missing = [p for p in params if p not in ("self", "args", "kwargs") and f"{p}:" not in doc and f"``{p}``" not in doc]
            if missing:
                problems.append(f"{name}: docstring does not name {missing}")
    assert not problems, "\n".join(problems)


def test_every_top_level_function_is_jitted_or_says_it_is_host_code():
    """Issue 19: a notebook user can tell from the docs which functions run compiled. Every
    public function of ``ddid_jax`` is a jitted wrapper (``jax.jit`` / ``eqx.filter_jit``, or the
    package's :class:`~ddid_jax.aot.CachedFunction`) or its docstring says it is host code."""
    import inspect

    import ddid_jax
    from ddid_jax.aot import CachedFunction

    jitted, host, neither = [], [], []
    for name in ddid_jax.__all__:
        obj = getattr(ddid_jax, name)
        if inspect.isclass(obj) or not callable(obj):
            continue
        if isinstance(obj, CachedFunction) or hasattr(obj, "lower"):
            jitted.append(name)
        elif "host code" in (inspect.getdoc(obj) or "").lower():
            host.append(name)
        else:
            neither.append(name)
    assert not neither, f"neither jitted nor documented as host code: {neither}"
    # the array-level dynamics are the jitted ones
    assert {"inverse_dynamics", "inverse_dynamics_sequence", "mass_matrix", "bias_force"} <= set(jitted), jitted
    assert {"solve", "load_trial", "plot_forces", "render_clip", "edit_motion"} <= set(host), host


def test_every_public_name_of_every_module_has_a_docstring():
    """Issue 19: the API reference documents every public function and class of every module
    (the names of its ``__all__``, else those it defines without a leading underscore)."""
    import importlib
    import inspect
    import pkgutil

    import ddid_jax

    missing = []
    for info in pkgutil.walk_packages(ddid_jax.__path__, "ddid_jax."):
        mod = importlib.import_module(info.name)
        names = getattr(mod, "__all__", None)
        if names is None:
            names = [n for n in vars(mod) if not n.startswith("_")]
        for n in names:
            obj = getattr(mod, n, None)
            own = getattr(obj, "__module__", None) == mod.__name__ or (names is getattr(mod, "__all__", None))
            if not (inspect.isfunction(obj) or inspect.isclass(obj) or hasattr(obj, "lower")) or not own:
                continue
            if getattr(obj, "__module__", "").split(".")[0] != "ddid_jax" and not hasattr(obj, "lower"):
                continue
            if len(inspect.getdoc(obj) or "") < 20:
                missing.append(f"{info.name}.{n}")
    assert not missing, f"public names without a docstring: {missing}"
