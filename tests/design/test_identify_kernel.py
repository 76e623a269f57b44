"""The identification kernel's model against the independent NumPy gear: its window solves (constant
speed and V(t)) reproduce scipy's DOP853 on tests/reference_nlg5.py, and its observability rule keeps
the bending angle out of a psi-only fit."""

import jax.numpy as jnp
import numpy as np
from identification_records import TRUTH
from reference_nlg5 import rhs
from scipy.integrate import solve_ivp

import shimmy_jax as sj
from shimmy_jax.design.identification._identify import _args
from shimmy_jax.design.identification._kernel import Kernel
from shimmy_jax.design.identification._layout import build_layout
from shimmy_jax.design.identification._setup import observable_states
from shimmy_jax.design.identification._solve import predict


def test_window_solves_match_the_independent_solver(standard_params):
    t = np.linspace(0.0, 0.1, 51)
    v_t = 30.0 + 100.0 * t  # accelerating 30 -> 40 m/s
    y0 = np.array([0.01, 0.3, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-3])
    records = [sj.Record(t, 20.0, {"psi": np.zeros_like(t), "alpha": np.zeros_like(t)}, "const"),
               sj.Record(t, v_t, {"psi": np.zeros_like(t)}, "ramp")]
    model = sj.NLG5()
    layout = build_layout(records, ("psi", "alpha"), None)
    kernel = Kernel(model, ("K_psi",), ("psi", "alpha"), True, 1e-10, 1e-12, 8192)
    W = layout["t0"].size
    guess = np.tile(y0, (W, 1))
    winv = np.ones((W, 2))
    a = _args(layout, standard_params, np.array([20000.0]), np.array([True]), guess, np.ones_like(guess),
              np.zeros_like(guess, bool), np.ones(9, bool), winv, 0.0)
    obs = np.asarray(predict(kernel, {"theta": jnp.zeros(1), "u": jnp.zeros((W, 9))}, a)[0])
    const = solve_ivp(lambda s, y: rhs(s, y, TRUTH, 20.0), (0, 0.1), y0, "DOP853", t_eval=t, rtol=1e-11, atol=1e-13)
    ramp = solve_ivp(lambda s, y: rhs(s, y, TRUTH, float(np.interp(s, t, v_t))), (0, 0.1), y0, "DOP853", t_eval=t,
                     rtol=1e-11, atol=1e-13)
    np.testing.assert_allclose(obs[0, :51, 0], const.y[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(obs[0, :51, 1], const.y[8] / TRUTH["sigma"], rtol=0, atol=1e-8)
    np.testing.assert_allclose(obs[1, :51, 0], ramp.y[0], rtol=0, atol=1e-9)
    assert np.max(np.abs(const.y[0] - ramp.y[0])) > 1e-4  # the speed profile matters at this tolerance


def test_observable_states(standard_params):
    seen = observable_states(sj.NLG5(), standard_params, ("psi",), 20.0)
    names = np.array(sj.NLG5.state_names)
    assert set(names[~seen]) == {"delta", "ddelta"}
    assert observable_states(sj.NLG5(), standard_params, ("delta",), 20.0).all()
