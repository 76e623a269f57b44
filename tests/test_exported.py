"""The cache of exported programs (`shimmy_jax._exported`): a warm process traces nothing it kept,
gets the same bits, and never takes a program its key does not name completely.

The ground truth for "the same bits" is the same computation with the cache off (no compilation
cache directory), in a process of its own.
"""

import os
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import _exported
from shimmy_jax.analysis._critical import _critical_batch

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import json, sys
import jax
if sys.argv[2] != "off":
    jax.config.update("jax_compilation_cache_dir", sys.argv[2])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
import numpy as np
import shimmy_jax as sj
from shimmy_jax import _exported

calls = [0]
field = sj.NLG5.vector_field
def counted(self, t, y, args):  # runs only while a program is traced
    calls[0] += 1
    return field(self, t, y, args)
sj.NLG5.vector_field = counted

p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
c = sj.critical_speeds(p, 0.5, 90.0).report()
s = sj.simulate(p, 30.0, t_final=0.3)
r = sj.rollout(p, sj.linear_speed(40.0, decel=[20.0], v_end=25.0), t_final=0.5)
np.savez(sys.argv[1], speeds=np.array([x["speed_mps"] for x in c.crossings]),
         l1=np.array([x["lyapunov_1"] for x in c.crossings]), ys=np.asarray(s.ys), rollout=r.ys,
         steps=r.num_steps, traced=calls[0], **{k: v for k, v in _exported.STATS.items()})
"""


def _run(out: Path, cache: str) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", SCRIPT, str(out), cache], env=env, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    with np.load(out) as z:
        return {k: z[k] for k in z.files}


def test_a_warm_process_traces_nothing_it_kept_and_gets_the_same_bits(tmp_path):
    cache = str(tmp_path / "cache")
    cold = _run(tmp_path / "cold.npz", cache)
    warm = _run(tmp_path / "warm.npz", cache)
    off = _run(tmp_path / "off.npz", "off")
    assert cold["saved"] >= 4 and cold["loaded"] == 0 and cold["traced"] > 0
    assert warm["loaded"] == cold["saved"] and warm["saved"] == 0
    assert warm["traced"] == 0  # no program that evaluates the gear's field was traced again
    assert off["saved"] == off["loaded"] == 0
    for k in ("speeds", "l1", "ys", "rollout", "steps"):
        np.testing.assert_array_equal(warm[k], cold[k], err_msg=k)
        np.testing.assert_array_equal(off[k], cold[k], err_msg=k)
    # A damaged file is replaced: the next process exports that program again and gets the same bits.
    files = sorted((tmp_path / "cache" / "exported").glob("*.bin"))
    assert len(files) == cold["saved"]
    files[0].write_bytes(b"damaged")
    again = _run(tmp_path / "again.npz", cache)
    assert again["saved"] == 1 and again["loaded"] == cold["saved"] - 1
    np.testing.assert_array_equal(again["speeds"], cold["speeds"])


def _key_of(fn, *args):
    leaves, treedef = jax.tree_util.tree_flatten((args, {}))
    return _exported._key(fn, leaves, treedef, [eqx.is_array(x) for x in leaves], False)


def _critical_args(model=None, n_cross=4):
    from shimmy_jax.analysis._critical import _flatten_batch, _padded_grid

    flat, _ = _flatten_batch(sj.NLG5Params.defaults().replace(C_psi=np.array([1.0, 2.0, 3.0, 4.0])))
    return (model or sj.NLG5(), flat, jnp.asarray(_padded_grid(np.linspace(0.5, 90.0, 200))), n_cross, 1e-10, 100)


class _ScriptModel(sj.NLG5):
    """A model defined outside the package: its source is not part of any key."""


def test_the_key_names_sources_versions_statics_and_shapes(monkeypatch):
    base = _key_of(_critical_batch, *_critical_args())
    assert base == _key_of(_critical_batch, *_critical_args())
    assert base != _key_of(_critical_batch, *_critical_args(n_cross=5))  # a static value
    assert base != _key_of(_critical_batch, *_critical_args(model=sj.NLG5(variant="printed")))  # a static field
    args = list(_critical_args())
    args[2] = jnp.asarray(np.linspace(0.5, 90.0, 512))
    assert base != _key_of(_critical_batch, *args)  # a shape
    with monkeypatch.context() as m:
        m.setattr(_exported, "_environment", lambda: "another version of the package")
        assert base != _key_of(_critical_batch, *_critical_args())
    with pytest.raises(_exported._Unkeyable):  # a model class from a user's script
        _key_of(_critical_batch, *_critical_args(model=_ScriptModel()))
    with pytest.raises(_exported._Unkeyable):  # a static value without a stable text form
        _key_of(_critical_batch, *_critical_args()[:3], lambda: 4, 1e-10, 100)
    for text in (repr(np.arange(2000.0)), repr(sj.NLG5)):  # a static field's array (summarised) or class
        with pytest.raises(_exported._Unkeyable):
            _exported._stable(text)
    with pytest.raises(_exported._Unkeyable):  # not an equinox kernel of the package
        _key_of(jax.jit(lambda x: x), jnp.ones(3))
    with pytest.raises(_exported._Unkeyable):  # a kernel defined outside the package's modules
        _key_of(eqx.filter_jit(lambda x: x), jnp.ones(3))
    # The variables equinox and JAX read: EQX_ON_ERROR changes how runtime checks are traced.
    with monkeypatch.context() as m:
        m.setenv("EQX_ON_ERROR", "nan")
        _exported._environment.cache_clear()
        assert base != _key_of(_critical_batch, *_critical_args())
    _exported._environment.cache_clear()
    assert base == _key_of(_critical_batch, *_critical_args())
