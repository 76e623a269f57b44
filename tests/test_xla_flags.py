"""XLA:CPU's concurrency-optimised scheduler is off after `import shimmy_jax`, and that is what
keeps the damper-tuning objective from deadlocking.

The deadlock case: 200 calls of the tuning objective over 60 speeds and 5 loads. With the
scheduler on, 14 of 14 processes hung (every thread idle), those timed within 20 calls; off, none did.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from shimmy_jax import _xla_flags

ROOT = Path(__file__).resolve().parent.parent

OBJECTIVE_LOOP = """
import jax, jax.numpy as jnp
import shimmy_jax as sj
from shimmy_jax.design._objective import _objective_and_grad
p = sj.NLG5Params.defaults().replace(K_psi=20000.0, C_psi=15.0, M_s=750.0).with_load_rule()
speeds, loads = jnp.linspace(1.0, 80.0, 60), jnp.linspace(6000.0, 12000.0, 5)
u = jnp.log(jnp.array([15.0]))
for i in range(200):
    jax.block_until_ready(_objective_and_grad(sj.NLG5(), p, ("C_psi",), u + 1e-4 * i, speeds, loads,
                                              15.0, 100.0, 0.0, 0.05))
print("done")
"""


def _python(code, xla_flags=None, timeout=120):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    return subprocess.run([sys.executable, "-W", "always", "-c", code], env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_flag_is_set_by_the_import():
    assert _xla_flags.FLAG in os.environ["XLA_FLAGS"].split()
    r = _python("import os, shimmy_jax; print(os.environ['XLA_FLAGS'])")
    assert r.returncode == 0 and r.stdout.split() == [_xla_flags.FLAG]


def test_users_own_setting_is_kept_and_other_flags_survive():
    r = _python("import os, shimmy_jax; print(os.environ['XLA_FLAGS'])",
                xla_flags="--xla_cpu_enable_concurrency_optimized_scheduler=true")
    assert r.stdout.split() == ["--xla_cpu_enable_concurrency_optimized_scheduler=true"]
    r = _python("import os, shimmy_jax; print(os.environ['XLA_FLAGS'])",
                xla_flags="--xla_force_host_platform_device_count=2")
    assert r.stdout.split() == ["--xla_force_host_platform_device_count=2", _xla_flags.FLAG]


def test_a_backend_started_first_is_warned_about():
    r = _python("import jax; jax.numpy.ones(1).block_until_ready(); import shimmy_jax")
    assert r.returncode == 0
    assert "RuntimeWarning" in r.stderr and "import shimmy_jax first" in r.stderr


def test_tuning_objective_does_not_deadlock():
    try:
        r = _python(OBJECTIVE_LOOP, timeout=150)
    except subprocess.TimeoutExpired:
        pytest.fail("200 calls of the tuning objective did not finish in 150 s (they take about 6 s): "
                    "XLA:CPU deadlocked")
    assert r.returncode == 0 and r.stdout.strip() == "done", r.stderr[-2000:]
