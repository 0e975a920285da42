"""The package's import graph has no cycles (lower layers never import upper ones).

Every ``import`` / ``from ... import`` of an imunav module anywhere in a module (at the top
or inside a function: a deferred import is still a dependency) is an edge; imports under
``if TYPE_CHECKING:`` are not. A cycle is a strongly connected component of more than one
module (Tarjan's algorithm, iterative), reported with its edges.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import imunav
from imunav._parallel import can_fork

SRC = Path(imunav.__file__).resolve().parent


def _modules(root: Path) -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, is a package) of every module under ``root`` (a package)."""
    out = {}
    for p in sorted(root.rglob("*.py")):
        parts = list(p.relative_to(root.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        out[".".join(parts)] = (p, is_pkg)
    return out


def _targets(mod: str, is_pkg: bool, node: ast.AST, mods: dict) -> list[str]:
    """The modules an import statement of ``mod`` names (a ``from pkg import sub`` names
    the submodule when there is one)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        assert isinstance(node, ast.ImportFrom)
        if node.level:
            base = mod.split(".") if is_pkg else mod.split(".")[:-1]
            if node.level > 1:
                base = base[: len(base) - (node.level - 1)]
            pkg = ".".join(base + ([node.module] if node.module else []))
        else:
            pkg = node.module or ""
        names = [f"{pkg}.{a.name}" if f"{pkg}.{a.name}" in mods else pkg for a in node.names]
    out = []
    for name in names:
        while name not in mods and "." in name:
            name = name.rsplit(".", 1)[0]
        if name in mods and name != mod:
            out.append(name)
    return out


def import_graph(root: Path) -> dict[str, set[str]]:
    """Module -> the package's modules it imports."""
    mods = _modules(root)
    graph: dict[str, set[str]] = {}
    for mod, (path, is_pkg) in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        typing_only = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
                typing_only.update(id(n) for n in ast.walk(node))
        graph[mod] = {
            t
            for node in ast.walk(tree)
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in typing_only
            for t in _targets(mod, is_pkg, node, mods)
        }
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (iterative Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def _describe(graph: dict[str, set[str]], comp: list[str]) -> str:
    return "; ".join(f"{m} -> {', '.join(sorted(graph[m] & set(comp)))}" for m in comp)


def test_no_import_cycles_in_imunav():
    graph = import_graph(SRC)
    assert len(graph) > 50 and "imunav.analyze" in graph  # the whole package was read
    found = cycles(graph)
    assert not found, "import cycles in src/imunav: " + " | ".join(
        _describe(graph, c) for c in found)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text, encoding="utf-8")


@pytest.mark.parametrize("closing_import", [
    "from .a import f\n",                       # relative, top level
    "def g():\n    from pkg.a import f\n",      # absolute, deferred inside a function
    "from ..a import f\n",                      # from a subpackage, two dots
])
def test_a_deliberate_cycle_is_found(tmp_path, closing_import):
    """A three-module cycle a -> sub.b -> c -> a (with the closing import written three
    ways) is found; without the closing import there is none; a TYPE_CHECKING import
    does not count."""
    c_path = "pkg/sub/c.py" if closing_import.startswith("from ..") else "pkg/c.py"
    c_mod = "pkg.sub.c" if c_path == "pkg/sub/c.py" else "pkg.c"
    files = {
        "pkg/__init__.py": "",
        "pkg/a.py": "from .sub import b\n\ndef f():\n    return b\n",
        "pkg/sub/__init__.py": "",
        "pkg/sub/b.py": f"import {c_mod}\n",
        c_path: "",
    }
    _write(tmp_path, files)
    assert cycles(import_graph(tmp_path / "pkg")) == []
    (tmp_path / c_path).write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\n")
    assert cycles(import_graph(tmp_path / "pkg")) == []
    (tmp_path / c_path).write_text(closing_import)
    graph = import_graph(tmp_path / "pkg")
    assert cycles(graph) == [sorted(["pkg.a", "pkg.sub.b", c_mod])], graph


def test_the_report_reads_the_analysis_and_computes_nothing_of_the_stages():
    """report/ depends on the Analysis value and plotting only: besides its own modules it
    imports the unit constants, the version and the process helper that draws figures in
    parallel (imunav._parallel, a utility that knows no stage), no stage (what a figure
    needs is computed by the stage that owns it and kept in the Analysis)."""
    graph = import_graph(SRC)
    allowed = {"imunav.units", "imunav._version", "imunav._parallel"}
    for mod, deps in graph.items():
        if mod == "imunav.report" or mod.startswith("imunav.report."):
            outside = {d for d in deps if not d.startswith("imunav.report")} - allowed
            assert not outside, f"{mod} imports {sorted(outside)}"


def _imported_by(code: str) -> set[str]:
    """The top modules of interest a fresh interpreter has imported after ``code``."""
    import json
    import subprocess
    import sys

    heavy = ["scipy.signal", "scipy.stats", "scipy.optimize", "scipy.ndimage", "matplotlib",
             "numba", "pandas", "rosbags"]
    probe = (f"{code}\nimport json, sys\n"
             f"print(json.dumps([m for m in {heavy!r} if m in sys.modules]))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env={**os.environ, "IMUNAV_FORK": "0"})
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_start_up_imports_only_what_the_command_uses():
    """``import imunav`` and ``imunav --help`` (every command's parser) load none of the
    heavy libraries (each is imported by the code that uses it, 0.3-1.4 s of CPU apiece);
    the Allan path needs neither scipy.stats nor scipy.optimize nor matplotlib (its plots
    are drawn by the renderer process), and the renderer module itself imports nothing
    heavy (the command imports it before its own work)."""
    assert _imported_by("import imunav") == set()
    assert _imported_by("from imunav.cli import build_parser\nbuild_parser()") == set()
    allan = _imported_by("import imunav.allan, imunav.noise, imunav.cli._allan")
    assert not allan & {"scipy.stats", "scipy.optimize", "scipy.signal", "matplotlib"}, allan
    assert _imported_by("import imunav.report.renderer") == set()
    # the probe itself sees a heavy import (the test can fail)
    assert "matplotlib" in _imported_by("import imunav.report.figures")


@pytest.mark.skipif(not can_fork(), reason="needs fork and two CPUs (the renderer process)")
def test_the_demo_process_leaves_matplotlib_to_its_renderer(tmp_path):
    """``imunav demo`` draws its figures in the renderer process: the command's own process
    never imports matplotlib (a second of its critical path), not even for the figures'
    file names, and still writes every figure."""
    probe = ("import json, sys\nfrom imunav.cli import main\n"
             f"rc = main(['demo', '-o', {str(tmp_path / 'out')!r}, '--quiet', '--duration', '120'])\n"
             "print(json.dumps([rc, [m for m in ('matplotlib', 'scipy.signal', 'scipy.stats')"
             " if m in sys.modules]]))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, env={k: v for k, v in os.environ.items()
                                          if k != "IMUNAV_FORK"})
    rc, heavy = json.loads(out.stdout.strip().splitlines()[-1])
    assert rc == 0 and heavy == [], out.stderr[-2000:]
    assert len(list((tmp_path / "out" / "figures").glob("*.png"))) >= 10
