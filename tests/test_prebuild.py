"""The kernel build of ``pip install -e`` (_build_backend/imunav_build.py, imunav._prebuild).

Oracles: numba's own cache index read by a fresh process, as the installed package reads it
(:func:`imunav._jit.missing_from_cache` with ``NUMBA_CACHE_DIR`` unset: the in-tree
``__pycache__`` cache), on a temporary copy of the sources with no cache at all; a kernel
made not to compile (deliberate corruption); ``pyproject.toml``'s own dependency list.
Each build compiles a small subset of the kernels, to stay quick.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BACKEND = ROOT / "_build_backend"
SMALL = ["imunav.filters", "imunav.stationary"]
"""Four kernels, a few CPU seconds of compiling."""

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the kernel build forks")


def _backend():
    sys.path.insert(0, str(BACKEND))
    try:
        import imunav_build
    finally:
        sys.path.remove(str(BACKEND))
    return imunav_build


def _copy_tree(tmp_path: Path) -> Path:
    """The project's sources, backend and pyproject in ``tmp_path/proj``, without any cache."""
    proj = tmp_path / "proj"
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info")
    shutil.copytree(ROOT / "src", proj / "src", ignore=ignore)
    shutil.copytree(BACKEND, proj / "_build_backend", ignore=ignore)
    for name in ("pyproject.toml", "README.md", "MANIFEST.in"):
        shutil.copy2(ROOT / name, proj / name)
    return proj


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    return {**env, **extra}


_CHECK = '''
import importlib, json, sys
sys.path.insert(0, sys.argv[1])
mods = sys.argv[2:]
for m in mods:
    importlib.import_module(m)
from imunav import _jit
specs = _jit.kernels(mods)
print(json.dumps(dict(file=_jit.__file__, kernels=[k.name for k in specs],
                      missing=[k.name for k in _jit.missing_from_cache(specs)])))
'''


def _cache_state(proj: Path, mods: list[str]) -> dict:
    """What a fresh process importing ``proj``'s package finds in numba's cache."""
    out = subprocess.run([sys.executable, "-c", _CHECK, str(proj / "src"), *mods],
                         env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["file"].startswith(str(proj))  # the copy's package, not the worktree's
    return r


def test_build_editable_fills_the_in_tree_cache(tmp_path, monkeypatch, capsys):
    """The backend's build_editable hook, as pip calls it in the source tree: setuptools'
    editable wheel (a stand-in here: the test environment need not have ``wheel``; pip's
    build environment and .ci/run's install run the real one), then the named modules'
    kernels in numba's cache next to the copy's sources."""
    proj = _copy_tree(tmp_path)
    before = _cache_state(proj, SMALL)
    n = len(before["kernels"])  # the kernels those modules declare (6 today)
    assert n >= 4 and before["missing"] == before["kernels"]
    b = _backend()
    calls = []
    monkeypatch.setattr(b._setuptools, "build_editable",
                        lambda *a: calls.append(a) or "imunav-0-py3-none-any.whl")
    monkeypatch.chdir(proj)
    monkeypatch.setenv("IMUNAV_BUILD_KERNELS", ",".join(SMALL))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "elsewhere"))
    assert b.build_editable(str(tmp_path / "wheels")) == "imunav-0-py3-none-any.whl"
    assert calls == [(str(tmp_path / "wheels"), None, None)]
    assert f"imunav: {n} kernels compiled into numba's cache" in capsys.readouterr().out
    assert _cache_state(proj, SMALL)["missing"] == []
    assert list((proj / "src" / "imunav" / "__pycache__").glob("filters.*.nbi"))
    assert not (tmp_path / "elsewhere").exists()  # NUMBA_CACHE_DIR of pip's caller unset
    monkeypatch.setenv("IMUNAV_BUILD_KERNELS", "0")
    b.build_editable(str(tmp_path / "wheels"))
    assert "kernels" not in capsys.readouterr().out  # skipped


_BROKEN = '''

@kernel(F8_1D)
def _broken_for_test(x):  # deliberately untypable: numba cannot compile it
    return x.no_such_attribute
'''


def test_a_failing_compile_does_not_fail_the_build(tmp_path):
    proj = _copy_tree(tmp_path)
    src = proj / "src" / "imunav" / "stationary.py"
    src.write_text(src.read_text() + _BROKEN)
    line = _backend().build_kernels(proj, ["imunav.stationary", "imunav.no_such_module"])
    assert "1 of 2 kernels not compiled (first: imunav.stationary._broken_for_test)" in line
    assert "modules not imported: imunav.no_such_module" in line
    assert "the first run will compile them instead" in line and "\n" not in line
    r = _cache_state(proj, ["imunav.stationary"])
    assert r["missing"] == ["imunav.stationary._broken_for_test"]  # the other one compiled


def test_a_crashing_build_does_not_fail_the_install(tmp_path):
    proj = _copy_tree(tmp_path)
    (proj / "src" / "imunav" / "_prebuild.py").write_text("raise SystemExit(3)\n")
    line = _backend().build_kernels(proj, SMALL)
    assert "kernels not compiled" in line and "the first run will compile" in line


def test_build_requirements_are_the_runtime_specifiers(monkeypatch):
    import tomllib

    b = _backend()
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    reqs = b.kernel_requirements(ROOT)
    assert set(reqs) <= set(deps)
    assert sorted(r.split(">")[0].split("=")[0].strip() for r in reqs) == sorted(b.KERNEL_IMPORTS)
    monkeypatch.chdir(ROOT)
    monkeypatch.setenv("IMUNAV_BUILD_KERNELS", "1")
    assert set(reqs) <= set(b.get_requires_for_build_editable())
    monkeypatch.setenv("IMUNAV_BUILD_KERNELS", "0")
    assert not set(reqs) & set(b.get_requires_for_build_editable())


_IMPORTS = '''
import importlib, json, sys
from importlib.metadata import packages_distributions
from imunav._prebuild import planned_modules
for m in planned_modules():
    importlib.import_module(m)
top = packages_distributions()
dists = sorted({d for name in list(sys.modules) for d in top.get(name.split(".")[0], [])})
print(json.dumps(dists))
'''


def test_kernel_modules_import_only_the_build_requirements():
    """The build environment has only :data:`KERNEL_IMPORTS` of the runtime dependencies:
    importing every kernel module must need no other (else the build compiles nothing)."""
    import re
    import tomllib

    b = _backend()
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    runtime = {re.match(r"[A-Za-z0-9._-]+", d).group(0).lower() for d in deps}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(_IMPORTS)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    imported = {d.lower() for d in json.loads(out.stdout.strip().splitlines()[-1])}
    assert imported & runtime <= set(b.KERNEL_IMPORTS), imported & runtime
