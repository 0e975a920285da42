"""The fusion's helpers compiled ahead by another process (a first run's forked stage,
imunav.fusion._compiled.compile_helpers_ahead): declared with the signature filter_run
calls them with, cached, and loaded (not compiled again) by filter_run's compile."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

_AHEAD = '''
import json, tempfile
from imunav import _jit
from imunav.fusion import _compiled
import imunav.fusion  # noqa: F401
_jit._LOCK_DIR.append(tempfile.mkdtemp())  # as in a first run with a helper process
n = _compiled.compile_helpers_ahead(_compiled.STAGE_AHEAD[:4])
again = _compiled.compile_helpers_ahead(_compiled.STAGE_AHEAD[:4])
print(json.dumps(dict(n=n, again=again)))
'''

_FILTER = '''
import json
from imunav._jit import kernels
from imunav.fusion import _compiled
import imunav.fusion  # noqa: F401
(k,) = [k for k in kernels(["imunav.fusion"]) if k.name.endswith(".filter_run")]
k.compile(k.argtypes)
hits = {h.name: sum(h.compiled.stats.cache_hits.values()) for h in _compiled._AHEAD}
sigs = {h.name: list(h.compiled.overloads) == [h.argtypes] for h in _compiled._AHEAD
        if h.compiled.overloads}
print(json.dumps(dict(hits=hits, sigs=sigs, ahead=list(_compiled.STAGE_AHEAD))))
'''


def _run(code: str, cache) -> dict:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "IMUNAV_FORK": "0"}
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_helpers_compiled_ahead_are_loaded_by_the_filters_compile(tmp_path):
    cache = tmp_path / "numba"
    r = _run(_AHEAD, cache)
    assert r == {"n": 4, "again": 0}  # compiled once; the second call finds them done
    f = _run(_FILTER, cache)
    assert all(f["sigs"].values()) and len(f["sigs"]) >= len(f["ahead"])
    first = f["ahead"][:4]
    assert all(f["hits"][n] >= 1 for n in first), f["hits"]  # loaded, not compiled
    assert all(f["hits"][n] == 0 for n in f["ahead"][4:])  # the others compiled there
