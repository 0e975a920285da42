"""First run and report writing: ``imunav demo`` from an empty numba cache against a warm
one, and the time of writing the report and files (figures serial against forked).

Run: ``.venv/bin/python benchmarks/bench_coldstart.py [--quick] [--repeat K]``.

* cold: ``imunav demo -o DIR`` as a user starts it (its entry point in a fresh process)
  with ``NUMBA_CACHE_DIR`` an empty folder: every kernel the run calls is compiled (the
  compile-ahead helper on a second core, :mod:`imunav._jit`); ``--serial`` rows add the
  same with ``IMUNAV_FORK=0`` (one process, as before the helper). The run's
  ``IMUNAV_JIT_LOG`` says when the helper was forked, when the forked fusion stage had
  its kernels, what the run compiled itself and how long the fusion stage waited
  (:func:`trace_summary`). ``--cold-only --repeat K``: K cold runs, each from its own
  empty cache.
* warm: the same command again on the now filled cache (best wall and least CPU of
  ``--repeat``; with imunav's bytecode cached too where the shell forbids writing it,
  :func:`warm_rows`).
* fresh install: a fresh clone of this repository's HEAD in a temporary folder, its own
  venv, ``pip install -e .`` timed (the build backend compiles every kernel into numba's
  in-tree cache, ``_build_backend/imunav_build.py``), then its first ``imunav demo`` with
  ``NUMBA_CACHE_DIR`` unset (the cache the install filled); the same with
  ``IMUNAV_BUILD_KERNELS=0`` (no kernel build: the first demo compiles, in-tree cache).
  pip's CPU includes its build environment and the compile processes.
* report: ``write_outputs`` (CSV, metrics, figures, the self-contained report) of the
  demo's analysis and of a one-hour 40 Hz drive's, figures drawn in one process and in
  one per CPU (:func:`imunav.report.document.render_figures`).

Wall and CPU seconds (the CPU of the command and every process it forked and waited for,
and apart: the run's own, its critical path, and the forked processes') and the load
average: on a shared machine the wall time includes waiting for a core, so the CPU
seconds are the figures to compare (the warm row is the run of least CPU).
Nothing here asserts a speed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import Row, Seconds, format_table, timed  # noqa: E402

__all__ = ["bench_demo_cold", "bench_demo_cold_warm", "bench_demo_warm", "bench_fresh_install",
           "bench_report", "fill_numba_cache", "trace_summary", "warm_rows", "main"]


_WRAPPER = (
    "import json, resource, sys\n"
    "from imunav.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "me = resource.getrusage(resource.RUSAGE_SELF)\n"
    "kids = resource.getrusage(resource.RUSAGE_CHILDREN)\n"
    "print(json.dumps(dict(main=me.ru_utime + me.ru_stime,\n"
    "                      forked=kids.ru_utime + kids.ru_stime)), file=sys.stderr)\n"
    "sys.exit(rc)\n"
)
"""``imunav``'s entry point (what the console script calls) in a fresh interpreter, which
reports its own CPU seconds and those of the processes it forked (the compile-ahead
helper, the figure processes) apart: the run's own CPU is its critical path."""


def _run_child(args: list[str], env: dict[str, str], python: str = sys.executable,
               cwd: str | None = None) -> tuple[Seconds, float, float]:
    """(wall and total CPU seconds, the main process' CPU s, its forked processes' CPU s)
    of ``imunav ARGS`` in a fresh process of ``python``."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([python, "-c", _WRAPPER, *args], env=env, cwd=cwd,
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"imunav {' '.join(args)} exited {out.returncode}: "
                           f"{out.stderr.strip()[-400:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    own = json.loads(out.stderr.strip().splitlines()[-1])
    return Seconds(wall, cpu), float(own["main"]), float(own["forked"])


_STOP_HELPER = {"IMUNAV_BACKGROUND_S": "0"}
"""The cold rows stop a first run's helper with the command instead of leaving it to
finish in the background (:func:`imunav._ahead.release_helper`), as a user's run does:
the same wall time (the command ends when it ends), but the helper's CPU is counted with
the run's (a helper left running is nobody's child to be waited for) and no helper of
one run competes with the next run."""


def _load() -> str:
    if not hasattr(os, "getloadavg"):
        return "load ?"
    return f"load {os.getloadavg()[0]:.1f}"


def trace_summary(log: str | Path) -> str:
    """One line from an ``IMUNAV_JIT_LOG`` of a cold run (:func:`imunav._ahead.log`), times
    in wall seconds since the command started: when the helper was forked, when the
    fusion's kernels were all in the cache (the forked stage's wait ends there), what the
    run compiled itself (kernels, wall s), what the forked stages waited for, and the
    helper's CPU seconds when it lowered its priority (what the run waited for was done)."""
    rows = [ln.split() for ln in Path(log).read_text().splitlines() if ln.strip()]
    if not rows:
        return "no trace"
    start = next((r for r in rows if r[2] == "command-start"), rows[0])
    t0, run = float(start[0]), start[1]
    helper = next((r[3] for r in rows if r[2] == "helper-forked"), None)

    def at(r) -> float:
        return float(r[0]) - t0

    parts = []
    forked = [r for r in rows if r[2] == "helper-forked"]
    if forked:
        parts.append(f"helper forked at {at(forked[0]):.2f} s")
    fusion = [r for r in rows if r[2] in ("compiled", "loaded") and r[3].startswith("imunav.fusion.")
              and r[1] != run]
    if fusion:
        parts.append(f"fusion kernels ready at {max(at(r) for r in fusion):.2f} s")
    own = [r for r in rows if r[2] == "compiled" and r[1] == run and float(r[4]) >= 0.01]
    # a kernel compiled while its caller compiles (nested): counted with the caller
    spans = [(float(r[0]) - float(r[4]), float(r[0])) for r in own]
    own = [r for r, (a, b) in zip(own, spans, strict=True)
           if not any(a2 < a and b <= b2 for a2, b2 in spans)]
    parts.append(f"run compiled {len(own)} kernels ({sum(float(r[4]) for r in own):.2f} s"
                 + (": " + ", ".join(r[3].rsplit(".", 1)[1] for r in own) if own else "") + ")")
    waits = [r for r in rows if r[2] == "waited" and r[1] not in (run, helper)]
    if waits:
        parts.append(f"forked stage waited {sum(float(r[4]) for r in waits):.2f} s")
    low = [r for r in rows if r[2] == "helper-lowered"]
    if low:
        parts.append(f"helper {float(low[0][5]):.2f} CPU s until nice 19 at {at(low[0]):.2f} s")
    twins = {r[3] for r in rows if r[2] == "twin"}
    parts.append(f"{len(twins)} twins taken")
    return "; ".join(parts)


def bench_demo_cold(repeat: int = 1, *, extra: tuple[str, ...] = ()) -> list[Row]:
    """Rows: the demo end to end, each of ``repeat`` runs from its own empty numba cache
    (best wall and least CPU), with :func:`trace_summary` of the best-wall run."""
    runs = []
    for _ in range(max(repeat, 1)):
        base = Path(tempfile.mkdtemp(prefix="imunav-bench-cold-"))
        try:
            env = {**os.environ, "NUMBA_CACHE_DIR": str(base / "numba"),
                   "IMUNAV_JIT_LOG": str(base / "jit.log"), **_STOP_HELPER}
            note = _load()
            sec, own, forked = _run_child(["demo", "-o", str(base / "out"), "--quiet", *extra],
                                          env)
            runs.append((sec, own, forked, note, trace_summary(base / "jit.log")))
        finally:
            shutil.rmtree(base, ignore_errors=True)
    best = min(runs, key=lambda r: float(r[0]))
    least = min(runs, key=lambda r: float(r[0].cpu))
    return [Row("demo end to end, EMPTY numba cache", "imunav demo -o DIR", 1,
                Seconds(float(best[0]), least[0].cpu), 1,
                note=f"best wall of {len(runs)} {float(best[0]):.2f} s (walls "
                + ", ".join(f"{float(r[0]):.2f}" for r in runs) + f"); least cpu "
                f"{least[0].cpu:.1f} s: run {least[1]:.1f} + forked {least[2]:.1f}; "
                f"best run: {best[4]}; {best[3]}", cpu_seconds=least[0].cpu)]


def bench_demo_cold_warm(repeat: int = 3, *, serial: bool = True,
                         extra: tuple[str, ...] = ()) -> list[Row]:
    """Rows: the demo end to end from an empty numba cache, then warm (best of
    ``repeat``); with ``serial`` the cold run once more with IMUNAV_FORK=0."""
    rows: list[Row] = []
    variants = [("", {})] + ([(" (IMUNAV_FORK=0: one process)", {"IMUNAV_FORK": "0"})]
                             if serial else [])
    for label, env_extra in variants:
        cache = tempfile.mkdtemp(prefix="imunav-bench-numba-")
        out = tempfile.mkdtemp(prefix="imunav-bench-demo-")
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, **_STOP_HELPER, **env_extra}
        try:
            note = _load()
            cold, own, forked = _run_child(["demo", "-o", str(Path(out) / "cold"), "--quiet",
                                            *extra], env)
            rows.append(Row("demo end to end, EMPTY numba cache" + label, "imunav demo -o DIR",
                            1, cold, 1, note=f"cpu {cold.cpu:.1f} s: run {own:.1f} + forked "
                            f"{forked:.1f}; fresh process; {note}", cpu_seconds=cold.cpu))
            if label:
                continue
            fill_numba_cache("demo", env)  # what the first run's helper left undone
            _run_child(["demo", "-o", str(Path(out) / "w"), "--quiet", *extra], env)
            rows += warm_rows(["demo", "-o", str(Path(out) / "w"), "--quiet", *extra], env,
                              "demo end to end", "imunav demo -o DIR", repeat)
        finally:
            shutil.rmtree(cache, ignore_errors=True)
            shutil.rmtree(out, ignore_errors=True)
    return rows


_CACHED = (
    "import importlib, json\n"
    "from imunav import _ahead, _jit, _prebuild\n"
    "for m in _prebuild.planned_modules():\n"
    "    importlib.import_module(m)\n"
    "ks = _jit.kernels()\n"
    "print(json.dumps([len(ks) - len(_jit.missing_from_cache(ks)), len(ks),\n"
    "                  _ahead.cache_is_warm(_ahead.COMMAND_PLANS['demo'])]))\n"
)
"""Run in the fresh install's venv: (kernels found in numba's cache, declared kernels,
whether the demo plan's stamp says warm)."""


def _timed_process(cmd: list[str], env: dict[str, str], cwd: Path) -> tuple[Seconds, str]:
    """Wall and CPU seconds (with every process it waited for) of ``cmd``, and its output."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {out.returncode}: {out.stderr[-400:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return Seconds(wall, cpu), out.stdout + out.stderr


def bench_fresh_install(*, without_kernels: bool = True) -> list[Row]:
    """Rows: ``pip install -e .`` of a fresh clone of HEAD into its own venv, then its first
    ``imunav demo`` (``NUMBA_CACHE_DIR`` unset); with ``without_kernels`` the same with
    ``IMUNAV_BUILD_KERNELS=0``. One run each (a fresh install happens once)."""
    root = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True, check=True).stdout.strip()
    rows: list[Row] = []
    variants = [("", {})] + ([(" (IMUNAV_BUILD_KERNELS=0)", {"IMUNAV_BUILD_KERNELS": "0"})]
                             if without_kernels else [])
    for label, extra in variants:
        base = Path(tempfile.mkdtemp(prefix="imunav-bench-install-"))
        try:
            clone = base / "imunav"
            subprocess.run(["git", "clone", "-q", str(root), str(clone)], check=True)
            subprocess.run([sys.executable, "-m", "venv", str(clone / ".venv")], check=True)
            py = str(clone / ".venv" / "bin" / "python")
            env = {k: v for k, v in os.environ.items()
                   if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH", "VIRTUAL_ENV",
                                "IMUNAV_BUILD_KERNELS")}
            env.update(extra)
            env.update(_STOP_HELPER)
            note = _load()
            pip, text = _timed_process([py, "-m", "pip", "install", "-v", "-e", "."], env, clone)
            built = [ln.strip() for ln in text.splitlines() if ln.strip().startswith("imunav:")]
            rows.append(Row(f"fresh `pip install -e .`{label}", f"clone of {head}, own venv", 1,
                            pip, 1, note=f"cpu {pip.cpu:.1f} s incl. the build environment"
                            + (f"; {built[-1][8:]}" if built else "") + f"; {note}",
                            cpu_seconds=pip.cpu))
            found = subprocess.run([py, "-c", _CACHED], env=env, cwd=base, capture_output=True,
                                   text=True)
            cached = (json.loads(found.stdout.strip().splitlines()[-1])
                      if found.returncode == 0 else None)
            note = _load()
            first, own, forked = _run_child(["demo", "-o", str(base / "demo"), "--quiet"], env,
                                            python=py, cwd=str(base))
            what = (f"{cached[0]} of {cached[1]} kernels cached, demo stamp "
                    f"{'warm' if cached[2] else 'stale'}" if cached else "cache not read")
            rows.append(Row(f"demo end to end, first run after a fresh `pip install -e`{label}",
                            "imunav demo -o DIR", 1, first, 1,
                            note=f"cpu {first.cpu:.1f} s: run {own:.1f} + forked {forked:.1f}; "
                            f"NUMBA_CACHE_DIR unset, {what}; {note}", cpu_seconds=first.cpu))
        finally:
            shutil.rmtree(base, ignore_errors=True)
    return rows


def warm_rows(args: list[str], env: dict[str, str], task: str, impl: str,
              repeat: int = 3) -> list[Row]:
    """Rows of ``imunav ARGS`` run ``repeat`` times on a warm numba cache (the caller ran it
    once before): the best wall and the least CPU of the runs, with the run's own CPU (its
    critical path) and its forked processes' apart. Where this shell keeps Python from
    writing bytecode (``PYTHONDONTWRITEBYTECODE``, as on our shared machine), a second row
    runs as an installed copy does after its first run, with imunav's ``.pyc`` files
    (written to a private ``PYTHONPYCACHEPREFIX`` by one untimed run first): compiling
    imunav's own sources again at every start is no cost users pay."""
    envs = [("warm numba cache", env)]
    prefix = None
    if env.get("PYTHONDONTWRITEBYTECODE"):
        prefix = tempfile.mkdtemp(prefix="imunav-bench-pyc-")
        pyc = {k: v for k, v in env.items() if k != "PYTHONDONTWRITEBYTECODE"}
        pyc["PYTHONPYCACHEPREFIX"] = prefix
        _run_child(args, pyc)  # writes the bytecode
        envs.append(("warm numba cache and bytecode", pyc))
    rows: list[Row] = []
    try:
        for label, e in envs:
            runs = []
            for _ in range(max(repeat, 1)):
                note = _load()
                runs.append((*_run_child(args, e), note))
            wall = min(float(r[0]) for r in runs)
            best, own, forked, note = min(runs, key=lambda r: float(r[0].cpu))
            rows.append(Row(f"{task}, {label}", impl, 1, Seconds(wall, best.cpu), 1,
                            note=f"best wall of {len(runs)} {wall:.2f} s; least cpu "
                            f"{best.cpu:.2f} s: run {own:.2f} + forked {forked:.2f}; walls "
                            + ", ".join(f"{float(r[0]):.2f}" for r in runs) + f"; {note}",
                            cpu_seconds=best.cpu))
    finally:
        if prefix:
            shutil.rmtree(prefix, ignore_errors=True)
    return rows


_FILL = (
    "import importlib, sys\n"
    "from imunav import _ahead, _jit\n"
    "mods = _ahead.COMMAND_PLANS[sys.argv[1]]\n"
    "for m in mods:\n"
    "    importlib.import_module(m)\n"
    "for k in _jit.missing_from_cache(_jit.kernels(list(mods))):\n"
    "    k.compile(k.argtypes)\n"
    "_ahead.write_stamp(mods)\n"
)


def fill_numba_cache(command: str, env: dict[str, str]) -> None:
    """Compile every kernel of ``imunav COMMAND``'s plan into ``env``'s numba cache (and
    stamp it): a warm row must not time runs whose compile-ahead helper is still filling
    the cache (it is stopped when the analysis ends, so on a loaded machine a few runs
    after the first still had 16 of the demo's 34 kernels missing and paid 2-5 s of
    helper CPU each)."""
    subprocess.run([sys.executable, "-c", _FILL, command], env=env, check=True,
                   capture_output=True)


def bench_demo_warm(repeat: int = 3) -> list[Row]:
    """The warm rows of :func:`bench_demo_cold_warm` alone: a private numba cache filled
    (:func:`fill_numba_cache`, then one untimed demo), then :func:`warm_rows`."""
    cache = tempfile.mkdtemp(prefix="imunav-bench-numba-")
    out = tempfile.mkdtemp(prefix="imunav-bench-demo-")
    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
    try:
        fill_numba_cache("demo", env)
        _run_child(["demo", "-o", str(Path(out) / "fill"), "--quiet"], env)
        return warm_rows(["demo", "-o", str(Path(out) / "w"), "--quiet"], env,
                         "demo end to end", "imunav demo -o DIR", repeat)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
        shutil.rmtree(out, ignore_errors=True)


@contextlib.contextmanager
def _env(**kv: str) -> Iterator[None]:
    old = {k: os.environ.get(k) for k in kv}
    os.environ.update(kv)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def bench_report(repeat: int = 3, *, hour: bool = True) -> list[Row]:
    """Rows: ``write_outputs`` of the demo's analysis and (``hour``) of a one-hour 40 Hz
    drive's, figures in one process and in one per CPU (best of ``repeat`` each)."""
    from bench_analyze import long_drive

    from imunav.analyze import analyze, write_outputs
    from imunav.sim import simulate

    rows: list[Row] = []
    circles = simulate("circles", seed=0)
    cases = [("demo", simulate("driving", seed=0))]
    if hour:
        cases.append(("one-hour 40 Hz drive", simulate(long_drive(3600.0), seed=1)))
    for name, drive in cases:
        a = analyze(circles.recording, drive.recording, truth=drive.truth)
        n = len(drive.recording.imu)
        with tempfile.TemporaryDirectory() as td:
            write_outputs(a, Path(td) / "warm")  # imports, fonts
            for k, (label, env) in enumerate((
                    ("figures in one process", {"IMUNAV_FORK": "0"}),
                    ("figures in one process per CPU", {"IMUNAV_FORK": "1"}))):
                runs = []
                with _env(**env):
                    for i in range(max(repeat, 1)):
                        k0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                        sec = timed(lambda a=a, d=Path(td) / f"out{k}_{i}": write_outputs(a, d))
                        k1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                        runs.append((sec, (k1.ru_utime - k0.ru_utime) + (k1.ru_stime - k0.ru_stime)))
                best, kids = min(runs, key=lambda r: float(r[0]))
                rows.append(Row(f"report and files: {name}", f"write_outputs, {label}", n,
                                best, n, note=f"cpu: this process {best.cpu:.2f} s + forked "
                                f"{kids:.2f} s; best of {len(runs)}; {_load()}",
                                cpu_seconds=best.cpu))
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true",
                    help="no one-process cold row, no one-hour report, one repeat")
    ap.add_argument("--repeat", type=int, default=3, help="warm runs (best reported)")
    ap.add_argument("--no-install", action="store_true",
                    help="no fresh-install rows (two clones, two pip installs)")
    ap.add_argument("--install-only", action="store_true", help="only the fresh-install rows")
    ap.add_argument("--warm-only", action="store_true",
                    help="only the warm demo rows (its cache filled by one untimed run)")
    ap.add_argument("--cold-only", action="store_true",
                    help="only the empty-cache demo row (--repeat runs, each from an empty "
                         "cache, with the compile trace)")
    args = ap.parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    if args.cold_only:
        rows = bench_demo_cold(repeat)
        print(f"{os.cpu_count()} CPUs, {_load()} at the end")
        print(format_table(rows))
        return 0
    if args.install_only:
        print(format_table(bench_fresh_install(without_kernels=not args.quick)))
        return 0
    if args.warm_only:
        rows = bench_demo_warm(repeat)
        print(f"{os.cpu_count()} CPUs, {_load()} at the end")
        print(format_table(rows))
        return 0
    rows = bench_demo_cold_warm(repeat, serial=not args.quick)
    if not args.no_install:
        rows += bench_fresh_install(without_kernels=not args.quick)
    rows += bench_report(repeat, hour=not args.quick)
    print(f"{os.cpu_count()} CPUs, {_load()} at the end")
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
