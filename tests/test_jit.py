"""The compiled kernels' disk cache (fdi._jit): keyed by the sources' contents, callees included."""

import json
import os
import shutil
import subprocess
import sys
import textwrap

CALLEE = "from fdi._jit import kernel\n\n\n@kernel\ndef g(x):\n    return x + {inc}\n"
CALLER = textwrap.dedent("""
    from fdi._jit import kernel
    from kb import g


    @kernel
    def f(x):
        return 2.0 * g(x)
    """)
RUN = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, sys.argv[1])
    import ka
    from fdi._jit import compiled
    twin = compiled(ka.f)
    print(json.dumps({"value": twin(1.0), "hits": sum(twin.stats.cache_hits.values()),
                      "misses": sum(twin.stats.cache_misses.values())}))
    """)


def _run(folder, cache):
    env = dict(os.environ, FDI_CACHE_DIR=str(cache))
    proc = subprocess.run([sys.executable, "-c", RUN, str(folder)], capture_output=True, text=True, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.splitlines()[-1])


def test_the_cache_follows_the_sources_contents_not_their_place_and_a_changed_callee_compiles_again(tmp_path):
    """Compiled in one folder, found from a copy elsewhere (new paths, new modification times: a fresh checkout);
    a change to the callee's file, not the caller's, compiles the caller again and gives the new result (Numba's
    own cache would have kept the old callee compiled into it)."""
    a, b, cache = tmp_path / "a", tmp_path / "b", tmp_path / "cache"
    a.mkdir()
    (a / "kb.py").write_text(CALLEE.format(inc="1.0"))
    (a / "ka.py").write_text(CALLER)
    first = _run(a, cache)
    assert first == {"value": 4.0, "hits": 0, "misses": 1}
    assert len(list((cache / "numba").iterdir())) == 2  # one folder per kernel: f (with g's file in its key), g
    shutil.copytree(a, b)
    assert _run(b, cache) == {"value": 4.0, "hits": 1, "misses": 0}
    (b / "kb.py").write_text(CALLEE.format(inc="2.0"))
    assert _run(b, cache) == {"value": 6.0, "hits": 0, "misses": 1}
