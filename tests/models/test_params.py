"""Parameter sets: defaults, overrides, files, and every refusal the docs promise."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import shimmy_jax as sj
from shimmy_jax import NLG5Params, ParameterError

POSITIVE = ["M_s", "M_u", "I_z", "I_x", "I_y", "I_p", "K_psi", "K_s", "K_delta", "K_t",
            "e", "A", "l_g", "R", "a", "sigma", "n", "F_z0"]
DAMPING = ["C_psi", "C_delta", "C_s", "C_t"]


def test_keys_are_the_spec_table():
    assert set(NLG5Params.keys()) == {
        "M_s", "M_u", "e", "tau", "A", "l_g", "K_psi", "C_psi", "K_s", "C_s", "K_delta", "C_delta",
        "I_z", "I_x", "I_y", "R", "a", "sigma", "K_t", "C_t", "c1", "c2", "c3", "F_z0", "F_z", "I_p", "n",
        "psi_freeplay", "freeplay_smoothing", "M_friction", "friction_smoothing", "C_psi2",
    }


def test_all_fields_float64_and_pytree():
    p = NLG5Params.defaults()
    leaves = jax.tree_util.tree_leaves(p)
    assert len(leaves) == len(NLG5Params.keys())
    assert all(leaf.dtype == jnp.float64 for leaf in leaves)


@pytest.mark.parametrize("key", POSITIVE)
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_positive_quantities_refuse_nonpositive(key, value):
    with pytest.raises(ParameterError) as info:
        NLG5Params.defaults().replace(**{key: value})
    assert info.value.key == key and key in str(info.value) and "> 0" in str(info.value)


@pytest.mark.parametrize("key", DAMPING)
def test_dampings_refuse_negative(key):
    with pytest.raises(ParameterError, match=rf"{key} = -0.5.*>= 0"):
        NLG5Params.defaults().replace(**{key: -0.5})
    assert float(getattr(NLG5Params.defaults().replace(**{key: 0.0}), key)) == 0.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("key", ["K_psi", "c1", "C_psi", "tau"])
def test_non_finite_refused(key, value):
    with pytest.raises(ParameterError, match="not finite"):
        NLG5Params.defaults().replace(**{key: value})


@pytest.mark.parametrize("value", ["abc", "1e5", None, True, [], {"a": 1}])
def test_non_numeric_refused(value):
    with pytest.raises(ParameterError, match="K_psi"):
        NLG5Params.defaults().replace(K_psi=value)


@pytest.mark.parametrize("bad,suggest", [("K_psy", "K_psi"), ("k_psi", "K_psi"), ("sigmaa", "sigma"),
                                         ("Ms", "M_s")])
def test_unknown_key_suggests_nearest(bad, suggest):
    with pytest.raises(ParameterError, match=rf"unknown parameter '{bad}'.*did you mean '{suggest}'"):
        NLG5Params.defaults().replace(**{bad: 1.0})


def test_caster_angle_range():
    with pytest.raises(ParameterError, match="tau"):
        NLG5Params.defaults().replace(tau=2.0)
    assert float(NLG5Params.defaults().replace(tau=-0.05).tau) == -0.05


def test_nothing_clipped_and_overrides_kept():
    p = NLG5Params.defaults().replace(K_psi=1.0, C_psi=0.0, c1=5.0)  # K_psi at the bottom of its range
    assert float(p.K_psi) == 1.0 and float(p.C_psi) == 0.0 and float(p.c1) == 5.0


def test_speed_refused_when_negative_or_nan():
    for V in (-1.0, math.nan, math.inf):
        with pytest.raises(sj.ArgumentError, match="V"):
            sj.simulate(V=V, t_final=0.01)


def test_load_rule():
    p = NLG5Params.defaults().replace(M_s=1000.0).with_load_rule()
    assert float(p.F_z) == pytest.approx(9810.0)
    assert float(NLG5Params.defaults().with_load_rule(g=10.0).F_z) == pytest.approx(7500.0)


def test_toml_roundtrip(tmp_path):
    p = NLG5Params.defaults().replace(K_psi=12345.5, c2=-1.25)
    path = tmp_path / "gear.toml"
    p.write_toml(path)
    q = NLG5Params.from_toml(path)
    assert q.to_dict() == p.to_dict()


def test_toml_partial_and_table(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text('model = "nlg5"\n[parameters]\nK_psi = 20000\nC_psi = 15.0\n')
    p = NLG5Params.from_toml(path)
    assert float(p.K_psi) == 20000.0 and float(p.C_psi) == 15.0 and float(p.M_s) == 750.0


@pytest.mark.parametrize("text,match", [
    ("K_psi = ", "valid TOML"),
    ("K_psi = 'x'", "K_psi"),
    ("K_psy = 1.0", "did you mean 'K_psi'"),
    ("M_s = -750", "M_s"),
    ("C_psi = nan", "not finite"),
    ('model = "thota7"', "model"),
    ("[other]\nK_psi = 1", "other"),
])
def test_bad_toml_files(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=match) as info:
        NLG5Params.from_toml(path)
    assert "bad.toml" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(ParameterError, match="readable"):
        NLG5Params.from_toml(tmp_path / "nope.toml")


def test_set_overrides_parse():
    assert NLG5Params.parse_overrides(["K_psi=2e4", " C_psi = 15"]) == {"K_psi": 2e4, "C_psi": 15.0}
    for bad, match in [("K_psi", "KEY=VALUE"), ("K_psi=abc", "not a number"), ("M_s=0", "> 0"),
                       ("Kpsi=1", "did you mean")]:
        with pytest.raises(ParameterError, match=match):
            NLG5Params.parse_overrides([bad])


def test_batched_field_and_grad():
    p = NLG5Params.defaults().replace(K_psi=np.array([1e4, 2e4, 3e4]))
    assert p.batch_shape == (3,)
    with pytest.raises(ParameterError, match="K_psi = -1"):
        NLG5Params.defaults().replace(K_psi=np.array([1e4, -1.0]))
    model = sj.NLG5()
    y = jnp.zeros(9).at[0].set(0.01)
    g = jax.grad(lambda q: model.rhs(0.0, y, q, 20.0, sj.FlatRunway())[1])(NLG5Params.defaults())
    assert float(g.K_psi) == pytest.approx(-0.01 / 1.0)
