"""`_jit.compiled_lightly`: the kernels marked so are compiled with LLVM's optimisation off, the others
with JAX's defaults, and a light compilation gives the default compilation's results to rounding.

The ground truth is the same kernel compiled with JAX's default options (`.lower(...).compile()`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import _jit
from shimmy_jax.analysis import _critical
from shimmy_jax.analysis._maps import _locus_core
from shimmy_jax.simulation.rollout._fused import fused_lanes_solve


@pytest.fixture
def options_seen(monkeypatch):
    """The `compiler_options` of every compilation from now on (through `jax.stages.Lowered.compile`)."""
    seen = []
    real = jax.stages.Lowered.compile

    def compile(self, compiler_options=None):
        seen.append(compiler_options)
        return real(self, compiler_options=compiler_options)

    monkeypatch.setattr(jax.stages.Lowered, "compile", compile)
    monkeypatch.setattr(_jit, "_CACHE", {})
    return seen


def test_marked_kernels_get_the_light_options_and_integrators_the_defaults():
    assert _jit.compile_options(_critical._critical_batch) == {"xla_backend_optimization_level": 0}
    assert _jit.compile_options(_locus_core) == _jit.LIGHT_OPTIONS
    assert _jit.compile_options(fused_lanes_solve) is None
    assert _jit.compile_options(_jit.compile_options) is None


def test_critical_speeds_compiled_lightly_match_the_default_compilation(options_seen):
    model = sj.NLG5()
    params = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=np.array([15.0, 30.0, 60.0, 100.0]))
    params = params.with_load_rule()
    light = sj.critical_speeds(params, 0.5, 90.0, model=model)
    assert options_seen == [_jit.LIGHT_OPTIONS]

    flat, _ = _critical._flatten_batch(_critical._check_params(model, params))
    grid = jnp.asarray(_critical._padded_grid(light.grid))
    args = (model, flat, grid, 4, 1e-8, 100)
    default = _critical._critical_batch.lower(*args).compile(compiler_options=None)(*args)
    crossings, freq, _ = default
    assert options_seen[-1] is None
    np.testing.assert_array_equal(light.valid, np.asarray(crossings.valid))
    valid = light.valid
    np.testing.assert_allclose(light.speeds[valid], np.asarray(crossings.speeds)[valid], rtol=1e-12)
    np.testing.assert_allclose(light.frequency_hz[valid], np.asarray(freq)[valid], rtol=1e-12)
    np.testing.assert_allclose(light.grid_abscissa, np.asarray(crossings.grid_abscissa)[:, :light.grid.size],
                               rtol=1e-10, atol=1e-12)
    assert [round(v, 3) for v in light.report(0).critical_speeds_mps] == [10.25, 58.301]
