import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

import shimmy_jax  # noqa: E402,F401  (float64 on before any test builds arrays)

STANDARD_SHIMMY = dict(K_psi=20000.0, C_psi=15.0, M_s=750.0)
"""The standard shimmying case: Table 1 with a softer strut, F_z = M_s g."""


@pytest.fixture
def standard_params():
    return shimmy_jax.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule()


@pytest.fixture
def run_script(tmp_path):
    """Runs a Python script in a fresh process (one that sets the CPU device count before JAX starts, say)
    with the arguments [out.npz, a store directory], the package and tests/ importable; returns the
    arrays it saved in out.npz."""

    def run(script: str, timeout: float = 300) -> dict:
        here = Path(__file__).resolve().parent
        env = dict(os.environ, PYTHONPATH=f"{here.parent}{os.pathsep}{here}")
        path = tmp_path / "out.npz"
        done = subprocess.run([sys.executable, "-c", script, str(path), str(tmp_path / "store")], env=env,
                              capture_output=True, text=True, timeout=timeout)
        assert done.returncode == 0, done.stderr[-3000:]
        with np.load(path) as z:
            return {k: z[k] for k in z.files}

    return run
