"""imunav's PEP 517 build backend: setuptools' own (``setuptools.build_meta``), except that
an editable install (``pip install -e``, what the README and ``.ci/run`` use) also compiles
every declared numba kernel into numba's cache next to the sources, so that the first
``imunav`` command after the install loads its kernels instead of compiling them.

* ``get_requires_for_build_editable``: setuptools' requirements plus the runtime
  dependencies the kernel modules import (:data:`KERNEL_IMPORTS`), with the version
  specifiers of ``[project].dependencies`` read from ``pyproject.toml`` (one list: the build
  environment's numba resolves to the one the install gets, and numba's cache index is only
  read by the numba version that wrote it).
* ``build_editable``: setuptools' editable wheel, then ``python -m imunav._prebuild`` from
  the source tree in a subprocess (one forked compile process per CPU) with
  ``NUMBA_CACHE_DIR`` unset, so the cache lands in the ``__pycache__`` folders next to the
  sources (numba's in-tree locator, keyed by the source's content hash). Whatever happens
  there (a kernel that does not compile, a missing dependency, a crash, a time-out) the
  install goes on and prints one line saying the first run will compile instead.
* ``IMUNAV_BUILD_KERNELS=0`` skips the kernel build (and its build requirements);
  ``IMUNAV_BUILD_KERNELS=mod1,mod2`` compiles only those modules' kernels.

A regular wheel (``pip install .``, ``pip wheel``) is setuptools' own: its kernels are
compiled on the first run, with the compile-ahead helper (docs/performance.md).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403 - every other hook is setuptools' own
from setuptools.build_meta import __all__ as _setuptools_all

__all__ = [*_setuptools_all, "KERNEL_IMPORTS", "kernel_requirements", "build_kernels"]

KERNEL_IMPORTS = ("numpy", "scipy", "numba", "pyproj")
"""The runtime dependencies that importing the kernel modules imports (llvmlite comes with
numba); tests/test_prebuild.py checks that they import no other."""

TIMEOUT_S = 1800.0
"""The kernel build's limit (a quiet 2-core machine needs about 30 s)."""


def _setting() -> str:
    return os.environ.get("IMUNAV_BUILD_KERNELS", "1").strip()


def _enabled() -> bool:
    return _setting().lower() not in ("0", "no", "false", "off")


def _modules() -> list[str]:
    """The modules named by ``IMUNAV_BUILD_KERNELS`` (none: every plan's)."""
    s = _setting()
    if s.lower() in ("", "1", "yes", "true", "on"):
        return []
    return [m.strip() for m in s.split(",") if m.strip()]


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def kernel_requirements(root: Path | str = ".") -> list[str]:
    """The entries of ``[project].dependencies`` in ``root/pyproject.toml`` that name one of
    :data:`KERNEL_IMPORTS`, as written there."""
    import tomllib

    with open(Path(root) / "pyproject.toml", "rb") as f:
        deps = tomllib.load(f)["project"]["dependencies"]
    want = {_norm(n) for n in KERNEL_IMPORTS}
    out = []
    for d in deps:
        m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", d)
        if m and _norm(m.group(1)) in want:
            out.append(d)
    return out


def build_kernels(root: Path | str = ".", modules: list[str] | None = None) -> str:
    """Compile the kernels of the source tree ``root`` (``modules``, default every plan's)
    into numba's in-tree cache in a subprocess; return (and print) its one line. Never
    raises."""
    root = Path(root).resolve()
    code = ("import sys; sys.path.insert(0, sys.argv[1]); "
            "from imunav._prebuild import main; sys.exit(main(sys.argv[2:]))")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    t0 = time.perf_counter()
    try:
        p = subprocess.Popen([sys.executable, "-c", code, str(root / "src"), *(modules or [])],
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True, start_new_session=True)
        try:
            out, err = p.communicate(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)  # the compile processes it forked too
            p.communicate()
            line = (f"imunav: kernel build stopped after {TIMEOUT_S:.0f} s: the first run "
                    f"will compile the rest instead")
        else:
            lines = [s for s in out.splitlines() if s.startswith("imunav:")]
            if p.returncode == 0 and lines:
                line = lines[-1]
            else:
                why = (err.strip().splitlines() or [f"exit status {p.returncode}"])[-1]
                line = f"imunav: kernels not compiled ({why}): the first run will compile them instead"
    except Exception as e:  # noqa: BLE001 - the install goes on whatever happens here
        line = f"imunav: kernels not compiled ({e}): the first run will compile them instead"
    line += f" [kernel build {time.perf_counter() - t0:.1f} s]"
    print(line, flush=True)
    return line


def get_requires_for_build_editable(config_settings=None):
    reqs = list(_setuptools.get_requires_for_build_editable(config_settings))
    if _enabled():
        try:
            reqs += kernel_requirements()
        except Exception as e:  # noqa: BLE001 - no kernel build then, the install goes on
            print(f"imunav: kernel build requirements not read ({e}): the first run will "
                  f"compile the kernels instead", flush=True)
    return reqs


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    name = _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
    if _enabled():
        build_kernels(".", _modules())
    return name
