"""Property-based tests: hostile parameter files and command-line values never crash.

Valid random parameter sets may be unstable or fail to solve, but always come back as a
result with a status; invalid ones always raise the documented `ParameterError` naming
the key, never a traceback from inside JAX.
"""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import shimmy_jax as sj
from shimmy_jax import NLG5Params, ParameterError
from shimmy_jax.cli import main

KEYS = NLG5Params.keys()
INFO = NLG5Params.INFO
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@st.composite
def valid_params(draw):
    """Every parameter scaled by a random factor of 1/10 to 10 (dampings may also be zero)."""
    values = {}
    for key, info in INFO.items():
        factor = 10.0 ** draw(st.floats(-1.0, 1.0))
        if info.kind == "nonnegative" and draw(st.booleans()) and draw(st.booleans()):
            values[key] = 0.0
        elif info.kind.startswith("open:"):
            values[key] = draw(st.floats(-1.2, 1.2))
        else:
            values[key] = info.default * factor
    return values


@settings(max_examples=40, **SETTINGS)
@given(values=valid_params(), V=st.floats(0.0, 90.0))
def test_random_valid_sets_never_crash(values, V):
    params = NLG5Params.from_dict(values)
    run = sj.simulate(params, V, t_final=0.2, dt_save=0.01, throw=False, max_steps=20_000)
    assert run.status in sj.STATUS_NAMES
    if run.ok:
        assert np.all(np.isfinite(run.ys))
    else:
        assert run.t_end < 0.2 + 1e-12 and run.message


def _invalid_value(kind):
    bad = [st.just(math.nan), st.just(math.inf), st.just(-math.inf),
           st.floats(1e16, 1e300), st.floats(-1e300, -1e16),
           st.text(max_size=8), st.booleans(), st.none(), st.lists(st.text(), min_size=1, max_size=2)]
    if kind == "positive":
        bad += [st.just(0.0), st.floats(-1e6, -1e-12)]
    if kind == "nonnegative":
        bad += [st.floats(-1e6, -1e-12)]
    if kind.startswith("open:"):
        bad += [st.floats(1.5708, 1e6), st.floats(-1e6, -1.5708)]
    return st.one_of(*bad)


@settings(max_examples=300, **SETTINGS)
@given(data=st.data())
def test_random_invalid_values_name_the_key(data):
    key = data.draw(st.sampled_from(KEYS))
    value = data.draw(_invalid_value(INFO[key].kind))
    # A string is refused even when it spells a number: parameter files hold numbers.
    with pytest.raises(ParameterError) as info:
        NLG5Params.defaults().replace(**{key: value})
    assert info.value.key == key and key in str(info.value)


@settings(max_examples=150, **SETTINGS)
@given(key=st.text(min_size=1, max_size=12).filter(lambda k: k not in KEYS))
def test_unknown_keys_refused(key):
    with pytest.raises(ParameterError, match="unknown parameter"):
        NLG5Params.defaults().replace(**{key: 1.0})


@settings(max_examples=150, **SETTINGS)
@given(cut=st.integers(0, 2000))
def test_truncated_toml_is_refused_or_valid(tmp_path_factory, cut):
    """A file cut anywhere is either refused with ParameterError or parses to valid values."""
    text = NLG5Params.defaults().replace(K_psi=20000.0).to_toml()
    path = tmp_path_factory.mktemp("t") / "cut.toml"
    path.write_text(text[: cut % (len(text) + 1)])
    try:
        p = NLG5Params.from_toml(path)
    except ParameterError as exc:
        assert "cut.toml" in str(exc)
    else:
        assert all(math.isfinite(v) for v in p.to_dict().values())


@settings(max_examples=150, **SETTINGS)
@given(text=st.text(max_size=60))
def test_arbitrary_toml_text(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("a") / "any.toml"
    path.write_text(text, encoding="utf-8")
    try:
        NLG5Params.from_toml(path)
    except ParameterError:
        pass


def test_empty_file_refused(tmp_path):
    path = tmp_path / "empty.toml"
    path.write_text("")
    with pytest.raises(ParameterError, match="no parameters"):
        NLG5Params.from_toml(path)


@settings(max_examples=150, **SETTINGS)
@given(key=st.sampled_from(KEYS + ("K_psy", "x", "")), value=st.text(max_size=12))
def test_cli_set_values(capsys, key, value):
    rc = main(["params", "--set", f"{key}={value}"])
    out = capsys.readouterr()
    assert "Traceback" not in out.err
    if rc == 0:
        x = float(value)
        assert math.isfinite(x) and abs(x) <= 1e15
    else:
        assert rc == 2 and out.err.count("\n") == 1 and "error:" in out.err


@settings(max_examples=25, **SETTINGS)
@given(speed=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0, 300),
                       st.floats(1080.0001, 1e15)))
def test_cli_speed_values(tmp_path_factory, capsys, speed):
    out = tmp_path_factory.mktemp("s")
    rc = main(["simulate", f"--speed-kmh={speed!r}", "--t-final", "0.05", "--dt-save", "0.01",
               "--out", str(out), "--force"])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if math.isfinite(speed) and 0 <= speed / 3.6 <= 300.0:  # the models' speed range, 0..300 m/s
        assert rc in (0, 1)
    else:
        assert rc == 2 and "--speed-kmh" in err
