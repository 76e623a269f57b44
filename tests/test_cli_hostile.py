"""Hostile command lines: every refusal is one line naming the option, before any work or file.

Each case here comes from a report of crashes, silent acceptances or partial output; the
property-based tests draw the command, the key and the value.
"""

import json
import math
import os
import stat

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shimmy_jax import NLG5Params
from shimmy_jax.cli import main

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
# Every command that takes the shared model options, with the option that gives it an output directory.
COMMANDS = ["simulate", "sweep", "stability", "stability-map", "cycles", "sensitivity", "tune-damper",
            "calibrate", "params"]
WITH_OUT = [c for c in COMMANDS if c != "params"]


def _one_line_error(rc, err, *needles):
    assert rc == 2, err
    assert "Traceback" not in err and err.count("\n") == 1 and "error:" in err, err
    for n in needles:
        assert n in err, (n, err)


# ----- A: array values in a parameter file ----------------------------------------------------------
@settings(max_examples=30, **SETTINGS)
@given(command=st.sampled_from(COMMANDS), key=st.sampled_from(NLG5Params.keys()),
       values=st.lists(st.floats(0.5, 2.0), min_size=1, max_size=3))
def test_array_in_parameter_file_refused_up_front(tmp_path_factory, capsys, command, key, values):
    d = tmp_path_factory.mktemp("a")
    base = float(NLG5Params.INFO[key].default)
    f = d / "batch.toml"
    f.write_text(f"{key} = {[base * v for v in values]!r}\n")
    out = d / "out"
    argv = [command, "--params", str(f)] + (["--out", str(out)] if command in WITH_OUT else [])
    rc = main(argv)
    _one_line_error(rc, capsys.readouterr().err, key, "batch.toml", "single number")
    assert not out.exists()
