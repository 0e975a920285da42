"""imunav._jit: declared kernel signatures and the first run's compile-ahead helper.

The helper's oracle is numba's own bookkeeping: a kernel the helper compiled is a cache
*hit* in the run (loaded from disk), one the run compiled is a *miss*, and each kernel is
compiled once in all (one entry in its cache index). Run in fresh processes with their own
empty NUMBA_CACHE_DIR, so that nothing of this test process' kernels is involved.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from imunav import _ahead, _jit

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="compile_ahead needs fork")

_TOY = '''
import numpy as np
from imunav._jit import F8_1D, I8, kernel

@kernel(F8_1D, I8)
def k0(x, n):
    s = 0.0
    for i in range(min(n, x.shape[0])):
        s += np.sin(x[i]) * np.cos(x[i])
    return s
'''


def _toy_modules(folder: Path, count: int) -> list[str]:
    names = []
    for i in range(count):
        name = f"toy_kernels_{i}"
        # distinct code per module, so that each is its own compile
        (folder / f"{name}.py").write_text(_TOY.replace("s = 0.0", f"s = {float(i)}"))
        names.append(name)
    return names


def _run(code: str, cache: Path | None, cwd: Path, **env: str) -> dict:
    full = {**os.environ, "PYTHONPATH": str(cwd), **env}
    if cache is not None:
        full["NUMBA_CACHE_DIR"] = str(cache)
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=full,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


_MAIN = '''
import importlib, json, sys
import numpy as np
from imunav import _jit
mods = {mods!r}
with _jit.compile_ahead(mods) as given:
    x = np.linspace(0.0, 1.0, 50)
    vals = [importlib.import_module(m).k0(x, 50) for m in mods]
    specs = _jit.kernels(mods)
    stats = [(sum(k.dispatcher.stats.cache_hits.values()),
              sum(k.dispatcher.stats.cache_misses.values())) for k in specs]
missing = len(_jit.missing_from_cache(specs))
print(json.dumps(dict(given=given, stats=stats, missing=missing, vals=vals,
                      sigs=[list(k.dispatcher.overloads) == [k.argtypes] for k in specs])))
'''


def test_helper_and_run_compile_each_kernel_once(tmp_path):
    mods = _toy_modules(tmp_path, 6)
    cache = tmp_path / "cache"
    r = _run(_MAIN.format(mods=mods), cache, tmp_path)
    assert r["given"] == 6  # all missing: all handed to the helper
    assert all(h + m == 1 for h, m in r["stats"])  # each loaded or compiled, once
    assert all(r["sigs"])  # the run's calls matched the declared signature
    assert r["missing"] == 0  # everything is in the disk cache afterwards
    index = sorted(cache.rglob("*.nbi"))
    assert len(index) == 6
    # a second run: warm, no helper, every kernel a cache hit, the same numbers
    r2 = _run(_MAIN.format(mods=mods), cache, tmp_path)
    assert r2["given"] == 0
    assert r2["stats"] == [[1, 0]] * 6
    assert r2["vals"] == r["vals"]


def test_helper_off_by_environment(tmp_path):
    mods = _toy_modules(tmp_path, 3)
    r = _run(_MAIN.format(mods=mods), tmp_path / "cache", tmp_path, IMUNAV_COMPILE_AHEAD="0")
    assert r["given"] == 0
    assert r["stats"] == [[0, 1]] * 3  # the run compiled every one itself


def test_demo_kernels_are_declared_planned_and_called_as_declared(tmp_path):
    """Every kernel the analysis calls is in its compile-ahead plan (analyze.KERNEL_MODULES)
    and was called with exactly its declared signature (else the helper would compile a
    specialization the run does not use). A short demo in a fresh process; the first call
    of each kernel in every process (the run's own and its forked fusion stage) logged by
    IMUNAV_JIT_LOG: the forked stage calls only kernels of the modules the helper compiles
    first (imunav._ahead.FORKED) or with a twin (so that a first run's fusion stage never
    compiles one on a third process), and nothing calls a kernel the plan says is never
    called (imunav._ahead.UNCALLED, compiled last)."""
    log = tmp_path / "jit.log"
    code = '''
    import json, os, tempfile
    from imunav import _jit
    from imunav.analyze import KERNEL_MODULES
    from imunav.cli import main
    main(["demo", "-o", tempfile.mkdtemp(), "--quiet", "--no-figures", "--no-report",
          "--duration", "120"])
    used = [k for k in _jit.kernels() if k.dispatcher.overloads]
    plan = {k.name for k in _jit.kernels(KERNEL_MODULES)}
    print(json.dumps(dict(
        pid=os.getpid(), twins=[k.name for k in _jit.kernels() if k.twin],
        used=[k.name for k in used],
        unplanned=[k.name for k in used if k.name not in plan],
        other_sig=[k.name for k in used if list(k.dispatcher.overloads) != [k.argtypes]])))
    '''
    # the package's usual cache: warm after the first run
    r = _run(code, None, tmp_path, IMUNAV_JIT_LOG=str(log))
    assert len(r["used"]) >= 15
    assert r["unplanned"] == []
    assert r["other_sig"] == []
    calls = [ln.split() for ln in log.read_text().splitlines()]
    first = [(int(c[1]), c[3]) for c in calls if c[2] in ("loaded", "compiled")]
    assert {name for pid, name in first if pid == r["pid"]} >= set(r["used"]) - {
        "imunav.ahrs._inv_norm"}  # the log sees every first call (a nested one: with its caller)
    forked = {name for pid, name in first if pid != r["pid"]}
    assert any(name.startswith("imunav.fusion.") for name in forked)  # the fusion stage ran
    assert {n for n in forked if not any(n.startswith(m + ".") for m in _ahead.FORKED)} \
        <= set(r["twins"])
    assert not {name for _, name in first} & set(_ahead.UNCALLED)


def test_kernels_by_module_prefix():
    import imunav.heading  # noqa: F401 - registers its kernels

    ks = _jit.kernels(["imunav.heading"])
    assert ks and all(k.name.startswith("imunav.heading.") for k in ks)
    assert all(isinstance(k.argtypes, tuple) and k.argtypes for k in ks)
    assert _jit.kernels(["imunav.no_such_module"]) == []


_EARLY = '''
import importlib, json, os, time
import numpy as np
from imunav import _ahead, _jit
mods = {mods!r}
with _ahead.early(mods, _jit.run_helper) as forked:
    helper = list(_ahead.HELPER)
    x = np.linspace(0.0, 1.0, 50)
    vals = [importlib.import_module(m).k0(x, 50) for m in mods]  # imported after the fork
    specs = _jit.kernels(mods)
    stats = [(sum(k.dispatcher.stats.cache_hits.values()),
              sum(k.dispatcher.stats.cache_misses.values())) for k in specs]
    if forked:  # let the helper see that nothing is missing and write the stamp
        os.waitpid(helper[0], 0)
        _ahead.HELPER.clear()
print(json.dumps(dict(forked=forked, stats=stats, vals=vals, warm=_ahead.cache_is_warm(mods),
                      missing=len(_jit.missing_from_cache(specs)))))
'''


def test_early_helper_forks_before_the_imports_and_stamps_a_warm_cache(tmp_path):
    """imunav._ahead.early: the helper forked before the kernel modules are imported
    compiles them (the run loads what it finished, compiles the rest, each once); once the
    whole plan is cached a stamp says so and the next run forks nothing; editing a source
    file makes the stamp stale (numba's own index would recompile that module too)."""
    mods = _toy_modules(tmp_path, 4)
    cache = tmp_path / "cache"
    r = _run(_EARLY.format(mods=mods), cache, tmp_path)
    assert r["forked"] is True
    assert all(h + m == 1 for h, m in r["stats"])
    assert r["missing"] == 0 and r["warm"] is True
    r2 = _run(_EARLY.format(mods=mods), cache, tmp_path)
    assert r2["forked"] is False  # the stamp: warm, no helper
    assert r2["stats"] == [[1, 0]] * 4 and r2["vals"] == r["vals"]
    src = tmp_path / f"{mods[0]}.py"
    src.write_text(src.read_text() + "\n# edited\n")
    r3 = _run(_EARLY.format(mods=mods), cache, tmp_path)
    assert r3["forked"] is True  # stale stamp: the helper finds the edited module's kernel


_FORKED = '''
import fcntl, importlib, json, os, sys, time
import numpy as np
from imunav import _ahead, _jit
mods, forked = {mods!r}, {forked!r}
with _ahead.early(mods, lambda m, f: _jit.run_helper(m, f, forked),
                  _jit.prepare_first_run) as started:
    imported = all(m in sys.modules for m in mods)  # by prepare, before the fork
    specs = _jit.kernels(forked)
    # the analysis forks its fusion stage once the helper runs: wait until the helper holds
    # the last forked kernel's lock (or the cache has it; at most 20 s)
    path = _ahead.lock_path(_ahead.LOCK_DIR[0], specs[-1].name)
    for _ in range(400):
        if not _jit.missing_from_cache(specs[-1:]):
            break
        fd = os.open(path, os.O_CREAT | os.O_RDWR, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fd, fcntl.LOCK_UN)
        except BlockingIOError:
            break
        finally:
            os.close(fd)
        time.sleep(0.05)
    x = np.linspace(0.0, 1.0, 50)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the forked stage: calls the forked modules' kernels, in order
        vals = [importlib.import_module(m).k0(x, 50) for m in forked]
        st = [(sum(k.dispatcher.stats.cache_hits.values()),
               sum(k.dispatcher.stats.cache_misses.values())) for k in specs]
        os.write(w, json.dumps(st).encode())
        os._exit(0)
    own = [m for m in mods if m not in forked]
    vals = [importlib.import_module(m).k0(x, 50) for m in own]
    os.waitpid(pid, 0)
    child = json.loads(os.read(r, 1 << 16))
    run = [(sum(k.dispatcher.stats.cache_hits.values()),
            sum(k.dispatcher.stats.cache_misses.values())) for k in _jit.kernels(own)]
print(json.dumps(dict(started=started, imported=imported, child=child, run=run)))
'''


def test_forked_stage_loads_what_the_helper_compiled_first(tmp_path):
    """imunav._ahead.early with a prepare step and forked modules (the analysis' fusion
    stage): the modules are imported in the run before the helper is forked, the helper
    takes the forked kernels' locks at once and compiles them first, so that a stage
    forked meanwhile waits and loads every one of them from the cache (a hit, never a
    miss: it compiles none itself), while the run's own kernels are each compiled or loaded
    once."""
    mods = _toy_modules(tmp_path, 7)
    forked = mods[3:]
    r = _run(_FORKED.format(mods=mods, forked=forked), tmp_path / "cache", tmp_path)
    assert r["started"] is True and r["imported"] is True
    assert r["child"] == [[1, 0]] * len(forked)
    assert all(h + m == 1 for h, m in r["run"])


def test_helper_order_of_the_analysis_plan():
    """The fusion's kernels first (the forked stage), in declaration order (strapdown
    first: the order the stage calls them); then the run's kernels without twin, last
    stage first; the twins and the kernels no run calls last (for the next run)."""
    import importlib

    for m in _ahead.ANALYSIS:  # their kernels register
        importlib.import_module(m)
    specs = _jit.kernels(_ahead.ANALYSIS)
    order = _jit._helper_order(specs, _ahead.FORKED)
    names = [k.name for k in specs]
    assert [k.name for k in order.reserved] == [
        n for n in names if n.startswith("imunav.fusion.") and n not in _ahead.FORKED_OWN]
    # compiled by the run while it waits for the stage, else by the helper after the rest
    assert set(_ahead.FORKED_OWN) <= {k.name for k in order.first}
    assert order.reserved[0].name == "imunav.fusion.strapdown._strapdown_kernel"
    assert not any(k.twin or k.name in _ahead.UNCALLED for k in order.first)
    assert all(k.twin or k.name in _ahead.UNCALLED for k in order.later)
    assert sorted(k.name for k in (*order.reserved, *order.first, *order.later)) == sorted(names)
    pos = [names.index(k.name) for k in order.first]
    assert pos == sorted(pos, reverse=True)  # last stage first
    assert set(_ahead.UNCALLED) <= set(names)  # no stale name
    assert _jit._helper_order(specs).reserved == ()  # no forked stage: nothing reserved


def test_stamp_names_the_plan_sources():
    from imunav import _ahead

    text = _ahead.stamp_text(_ahead.ANALYSIS)
    assert "ahrs.py" in text and "heading/_kernels.py" in text and "numba" in text
    assert _ahead.stamp_path(("a",)) != _ahead.stamp_path(("b",))


_SHORT = '''
import json, os
from imunav import _ahead, _jit
mods = {mods!r}
fail = {fail!r}
info = {{}}
try:
    with _ahead.early(mods, _jit.run_helper) as forked:
        if forked:
            info = dict(forked=forked, pid=_ahead.HELPER[0], folder=_ahead.LOCK_DIR[0])
        if fail:  # the command fails: the helper must not outlive it
            raise RuntimeError("the command failed")
except RuntimeError:
    pass
print(json.dumps(info))
'''


def _gone(pid: int) -> bool:
    """No such process, or a zombie (exited, not yet reaped by init)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True
    except OSError:  # no /proc
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        return False


def _wait_for(cond, seconds: float) -> bool:
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def test_a_command_shorter_than_the_compile_leaves_its_helper_to_finish(tmp_path,
                                                                        monkeypatch):
    """imunav._ahead.release_helper: a command that ends while its helper is still
    compiling (here at once, with six modules to compile) leaves the helper to finish in
    the background: the stamp appears after the command has exited (the next run is warm
    and forks nothing) and the helper removes its lock folder. Stopped instead (as before
    session 7, or with IMUNAV_BACKGROUND_S=0) a helper of a command shorter than a
    compile never completes the cache, and every run is a first run."""
    mods = _toy_modules(tmp_path, 6)
    cache = tmp_path / "cache"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))
    monkeypatch.syspath_prepend(str(tmp_path))
    r = _run(_SHORT.format(mods=mods, fail=False), cache, tmp_path)
    assert r["forked"] is True
    assert not _ahead.cache_is_warm(mods)  # the command ended before its helper
    assert _wait_for(lambda: _ahead.cache_is_warm(mods), 300)
    assert _wait_for(lambda: not os.path.exists(r["folder"]), 60)
    assert _wait_for(lambda: _gone(r["pid"]), 60)
    r2 = _run(_SHORT.format(mods=mods, fail=False), cache, tmp_path)
    assert r2 == {}  # warm: no helper forked


def test_a_failed_command_or_no_background_time_stops_the_helper(tmp_path, monkeypatch):
    """The helper does not outlive a command that fails, nor one run with
    IMUNAV_BACKGROUND_S=0; with a short background time it starts no kernel after it and
    leaves (its folder removed, the cache incomplete)."""
    mods = _toy_modules(tmp_path, 6)
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "c1"))
    monkeypatch.syspath_prepend(str(tmp_path))
    r = _run(_SHORT.format(mods=mods, fail=True), tmp_path / "c1", tmp_path)
    assert r["forked"] is True and _gone(r["pid"]) and not os.path.exists(r["folder"])
    assert not _ahead.cache_is_warm(mods)
    r = _run(_SHORT.format(mods=mods, fail=False), tmp_path / "c2", tmp_path,
             IMUNAV_BACKGROUND_S="0")
    assert _gone(r["pid"]) and not os.path.exists(r["folder"])
    r = _run(_SHORT.format(mods=mods, fail=False), tmp_path / "c3", tmp_path,
             IMUNAV_BACKGROUND_S="0.01")
    assert _wait_for(lambda: _gone(r["pid"]), 60)
    assert not os.path.exists(r["folder"])
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "c3"))
    assert not _ahead.cache_is_warm(mods)


_OWN = '''
import importlib, json, os
import numpy as np
from imunav import _ahead, _jit
mods = {mods!r}
for m in mods:
    importlib.import_module(m)
own = _jit.kernels(mods[-1:])[0].name
_ahead.FORKED_OWN = (own,)
order = _jit._helper_order(_jit.kernels(mods), mods)
with _ahead.early(mods, lambda m, f: _jit.run_helper(m, f, mods)) as started:
    n = _jit.compile_while_waiting()  # the helper is busy with the reserved ones
    missing = [k.name for k in _jit.missing_from_cache(_jit.kernels(mods[-1:]))]
    again = _jit.compile_while_waiting()
print(json.dumps(dict(started=started, n=n, again=again, missing=missing,
                      reserved=[k.name for k in order.reserved], own=own,
                      first=[k.name for k in order.first],
                      none=_jit.compile_while_waiting())))
'''


def test_the_run_compiles_the_stages_own_kernels_while_it_waits(tmp_path):
    """imunav._jit.compile_while_waiting: the kernels of imunav._ahead.FORKED_OWN are not
    reserved by the helper (it compiles them only after the rest, unless someone has);
    the run's process, waiting for its forked stage, compiles them into the cache (once:
    a second call finds them there) and does nothing without a helper."""
    mods = _toy_modules(tmp_path, 5)
    r = _run(_OWN.format(mods=mods), tmp_path / "cache", tmp_path, IMUNAV_BACKGROUND_S="0")
    assert r["started"] is True
    assert r["own"] not in r["reserved"] and r["own"] in r["first"]
    assert len(r["reserved"]) == 4
    assert r["n"] == 1 and r["missing"] == [] and r["again"] == 0
    assert r["none"] == 0
