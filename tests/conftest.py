import jax
import pytest

jax.config.update("jax_enable_x64", True)

import shimmy_jax  # noqa: E402,F401  (float64 on before any test builds arrays)

STANDARD_SHIMMY = dict(K_psi=20000.0, C_psi=15.0, M_s=750.0)
"""The standard shimmying case: Table 1 with a softer strut, F_z = M_s g."""


@pytest.fixture
def standard_params():
    return shimmy_jax.NLG5Params.defaults().replace(**STANDARD_SHIMMY).with_load_rule()
