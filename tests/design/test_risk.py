"""Risk under parameter uncertainty: distributions, the Routh-Hurwitz grid, probabilities, Sobol drivers, CLI.

Ground truth from outside the code: eigenvalues by `numpy.linalg.eigvals` of the Jacobian of the
independent NumPy model (tests/reference_nlg5.py, central differences); a critical damping found by
bisection on that model; binomial coverage; Sobol indices of additive functions in closed form.
"""

import json
import math

import jax
import numpy as np
import pytest
from reference_nlg5 import rhs as ref_rhs

import shimmy_jax as sj
from shimmy_jax import (
    ArgumentError,
    ParameterError,
    Uncertain,
    parse_uncertain,
    risk,
    sobol_first_order,
    wilson_interval,
)
from shimmy_jax.analysis import _hurwitz
from shimmy_jax.cli import main
from shimmy_jax.design._uncertain import uncertain_from_toml

MODEL = sj.NLG5()
P = sj.NLG5Params


@pytest.fixture(scope="module")
def calibrated():
    return sj.preset("paper-calibrated").with_load_rule()


def ref_abscissa(p: dict, V: float) -> float:
    """max Re lambda of the reference model's central-difference Jacobian at the zero state."""
    n = 9
    J = np.empty((n, n))
    for j in range(n):
        h = 1e-7
        e = np.zeros(n)
        e[j] = h
        J[:, j] = (ref_rhs(0.0, e, p, V) - ref_rhs(0.0, -e, p, V)) / (2 * h)
    return float(np.max(np.linalg.eigvals(J).real))


def as_dict(params, i=None) -> dict:
    out = {}
    for k in params.keys():
        v = np.asarray(getattr(params, k))
        out[k] = float(v if i is None or v.ndim == 0 else v[i])
    return out


# ----- distributions --------------------------------------------------------------------------------
def test_parse_round_trip_and_kinds():
    d = parse_uncertain(["C_psi=uniform:10:20", "K_psi = lognormal:30000:0.1", "K_t=normal:260000:1e4",
                         "M_s=truncnormal:800:100:600:1000"], P)
    assert [x.kind for x in d] == ["uniform", "lognormal", "normal", "truncnormal"]
    for x in d:
        assert parse_uncertain([x.spec()], P) == [x]
    assert d[1].median == pytest.approx(30000.0)
    assert d[3].median == pytest.approx(800.0)


@pytest.mark.parametrize("item,needle", [
    ("C_psi", "no '='"),
    ("C_psi=gamma:1:2", "unknown distribution 'gamma'"),
    ("C_psi=uniform:1", "uniform takes 2 numbers"),
    ("C_psi=uniform:1:x", "HI = 'x' is not a number"),
    ("C_psi=uniform:20:10", "LO < HI"),
    ("C_psi=normal:10:-1", "STD > 0"),
    ("C_psi=normal:10:nan", "finite"),
    ("K_psi=lognormal:-5:0.1", "MEDIAN > 0"),
    ("M_s=truncnormal:800:10:2000:3000", "no probability"),
])
def test_malformed_specs_name_option_value_and_format(item, needle):
    with pytest.raises(ArgumentError) as exc:
        parse_uncertain([item], P, option="--uncertain")
    text = str(exc.value)
    assert exc.value.key == "--uncertain" and item in text and needle in text and "uniform:LO:HI" in text


def test_unknown_key_and_range_outside_valid_range():
    with pytest.raises(ParameterError, match="did you mean 'C_psi'"):
        parse_uncertain(["C_psy=uniform:1:2"], P)
    with pytest.raises(ParameterError, match=r"C_psi = -1.*not accepted"):
        parse_uncertain(["C_psi=uniform:-1:2"], P)  # C_psi >= 0: the whole support must be valid
    with pytest.raises(ArgumentError, match="given twice"):
        parse_uncertain(["C_psi=uniform:1:2", "C_psi=uniform:3:4"], P)


def test_draw_outside_range_is_refused_not_clipped(calibrated):
    """A normal that reaches outside the key's range is refused up front with the probability of a bad draw
    (C_psi < 0 with probability Phi(-1.5) = 0.0668 for normal:15:10; a run used to stop at its first one)."""
    with pytest.raises(ParameterError) as exc:
        parse_uncertain(["C_psi=normal:15:10"], P)
    assert exc.value.key == "C_psi" and "0.0668" in str(exc.value) and "truncnormal" in str(exc.value)
    parse_uncertain(["C_psi=normal:15:1"], P)  # Phi(-15) ~ 4e-51: accepted
    # A distribution built past the parser is refused by `risk` the same way, before any draw.
    d = [Uncertain("C_psi", "normal", (15.0, 10.0))]
    with pytest.raises(ParameterError) as exc:
        risk(calibrated, d, [20.0], samples=500, chunk_size=500, progress=False, model=MODEL)
    assert exc.value.key == "C_psi" and "0.0668" in str(exc.value)  # risk checks before its first draw


def test_distribution_moments():
    rng = np.random.default_rng(3)
    u = rng.random(200_000)
    x = Uncertain("M_s", "truncnormal", (800.0, 200.0, 700.0, 1000.0)).ppf(u)
    assert x.min() >= 700.0 and x.max() <= 1000.0
    # Truncated normal mean m + s (phi(a) - phi(b)) / (Phi(b) - Phi(a)), a = -0.5, b = 1.
    phi = lambda z: math.exp(-z * z / 2) / math.sqrt(2 * math.pi)  # noqa: E731
    Phi = lambda z: 0.5 * (1 + math.erf(z / math.sqrt(2)))  # noqa: E731
    mean = 800 + 200 * (phi(-0.5) - phi(1.0)) / (Phi(1.0) - Phi(-0.5))
    assert x.mean() == pytest.approx(mean, abs=1.0)
    y = Uncertain("K_psi", "lognormal", (3e4, 0.2)).ppf(u)
    assert np.median(y) == pytest.approx(3e4, rel=0.01) and np.std(np.log(y)) == pytest.approx(0.2, rel=0.01)
    z = Uncertain("K_t", "normal", (2.6e5, 1e4)).ppf(u)
    assert z.mean() == pytest.approx(2.6e5, abs=100) and z.std() == pytest.approx(1e4, rel=0.01)


def test_toml_uncertain_table(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text('K_psi = 30000.0\n[uncertain]\nC_psi = "uniform:10:20"\nM_s = "normal:800:50"\n')
    assert float(P.from_toml(f).K_psi) == 30000.0  # the set takes the nominal values, the table is not a key
    d = uncertain_from_toml(f, P)
    assert [(x.key, x.kind, x.args) for x in d] == [("C_psi", "uniform", (10.0, 20.0)),
                                                    ("M_s", "normal", (800.0, 50.0))]
    f.write_text('[uncertain]\nC_psi = 3\n')
    with pytest.raises(ArgumentError, match="not a string"):
        uncertain_from_toml(f, P)


# ----- the Routh-Hurwitz grid against eigenvalues ------------------------------------------------------
def test_charpoly_matches_numpy():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((50, 9, 9)) * 10.0 ** rng.uniform(-2, 3, (50, 9, 9))
    c = np.asarray(jax.jit(_hurwitz.charpoly)(A))
    for i in range(50):
        ref = np.poly(A[i])[::-1]  # ascending
        scale = np.abs(ref).max()
        assert np.allclose(c[i], ref, rtol=1e-8, atol=1e-10 * scale)


def test_routh_grid_agrees_with_independent_eigenvalues(calibrated):
    """Every (sample, speed) away from the margin: the Routh verdict equals the sign of max Re lambda
    from numpy.linalg.eigvals of the independent NumPy model."""
    d = parse_uncertain(["C_psi=uniform:2:60", "K_psi=lognormal:32597:0.4", "K_t=uniform:1.5e5:4e5",
                         "M_s=uniform:500:1500", "sigma=uniform:0.2:0.5", "c1=uniform:-60000:-20000"], P)
    from shimmy_jax.design._uncertain import draw_uniforms
    from shimmy_jax.design.risk._samples import draw_params

    u = draw_uniforms(11, 0, 128, len(d))
    batch = draw_params(calibrated, d, u, load_rule=True)
    speeds = np.linspace(1.0, 90.0, 16)
    unstable, ok = _hurwitz.unstable_grid(MODEL, batch, speeds)
    assert ok.all()
    n_checked = 0
    for i in range(u.shape[0]):
        p = as_dict(batch, i)
        for j, V in enumerate(speeds):
            m = ref_abscissa(p, V)
            if abs(m) > 1e-4:
                assert unstable[i, j] == (m > 0), (i, V, m)
                n_checked += 1
    assert n_checked > 0.98 * unstable.size and 0.1 < unstable.mean() < 0.9


def test_direct_route_equals_interpolated_route(calibrated):
    d = parse_uncertain(["C_psi=uniform:2:60", "M_s=uniform:500:1500"], P)
    from shimmy_jax.design._uncertain import draw_uniforms
    from shimmy_jax.design.risk._samples import draw_params

    batch = draw_params(calibrated, d, draw_uniforms(5, 0, 128, 2), load_rule=True)
    speeds = np.linspace(2.0, 80.0, 16)
    nodes = _hurwitz.chebyshev_nodes(2.0, 80.0, 10)
    a, affine, _ = _hurwitz._affine_core(MODEL, batch, nodes, _hurwitz.barycentric_matrix(nodes, speeds))
    b, _ = _hurwitz._direct_core(MODEL, batch, speeds)
    assert np.asarray(affine).all()
    assert np.array_equal(np.asarray(a), np.asarray(b))


# ----- probabilities -----------------------------------------------------------------------------------
V_TEST = 25.0
CHUNK = 128  # one chunk size throughout: the compiled programs are shared
C_RANGE = (5.0, 40.0)


@pytest.fixture(scope="module")
def critical_damping(calibrated):
    """The C_psi below which the calibrated gear is unstable at 25 m/s, by bisection on the NumPy model."""
    p = as_dict(calibrated)
    f = lambda c: ref_abscissa(dict(p, C_psi=c), V_TEST)  # noqa: E731
    lo, hi = C_RANGE
    assert f(lo) > 0 > f(hi)
    unstable = [f(c) > 0 for c in np.linspace(lo, hi, 15)]
    assert unstable == sorted(unstable, reverse=True)  # one change: unstable below, stable above
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def test_probability_of_one_monotone_parameter(calibrated, critical_damping):
    p_exact = (critical_damping - C_RANGE[0]) / (C_RANGE[1] - C_RANGE[0])
    d = parse_uncertain([f"C_psi=uniform:{C_RANGE[0]}:{C_RANGE[1]}"], P)
    r = risk(calibrated, d, [V_TEST], samples=4000, chunk_size=CHUNK, seed=1, progress=False, model=MODEL)
    assert r.samples == 4000 and 0.2 < p_exact < 0.8
    assert r.ci95_low[0] <= p_exact <= r.ci95_high[0]
    assert r.drivers["C_psi"] == pytest.approx(1.0, abs=0.05)  # the only input explains all variance


@pytest.mark.slow  # kept out of the default run (under 10 minutes)
def test_wilson_coverage_over_seeds(calibrated, critical_damping):
    """The 95 % interval holds the exact probability for at least 34 of 40 seeds (P < 0.5 % to fail
    for a true 95 % interval; a Wald interval or a wrong z fails it)."""
    p_exact = (critical_damping - C_RANGE[0]) / (C_RANGE[1] - C_RANGE[0])
    d = parse_uncertain([f"C_psi=uniform:{C_RANGE[0]}:{C_RANGE[1]}"], P)
    covered = 0
    for seed in range(40):
        r = risk(calibrated, d, [V_TEST], samples=150, chunk_size=CHUNK, seed=seed, progress=False, model=MODEL)
        covered += int(r.ci95_low[0] <= p_exact <= r.ci95_high[0])
    assert 34 <= covered <= 40


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(np.array([0, 5, 10]), 10)
    assert lo[0] == 0.0 and hi[0] == pytest.approx(0.27753, abs=1e-5)
    assert lo[1] == pytest.approx(0.23659, abs=1e-5) and hi[1] == pytest.approx(0.76341, abs=1e-5)
    assert hi[2] == 1.0


# ----- Sobol indices -----------------------------------------------------------------------------------
def test_sobol_of_additive_functions():
    rng = np.random.default_rng(7)
    u = rng.random((40_000, 3))
    # Linear: S_i = a_i^2 / sum a^2 (equal variances 1/12).
    s = sobol_first_order(u, u[:, 0] + 2 * u[:, 1])
    assert s == pytest.approx([0.2, 0.8, 0.0], abs=0.02)
    # Nonlinear additive: Var(u) = 1/12, Var(u^2) = 4/45, Var(sin 2 pi u) = 1/2.
    y = u[:, 0] + u[:, 1] ** 2 + 0.5 * np.sin(2 * np.pi * u[:, 2])
    v = np.array([1 / 12, 4 / 45, 0.25 / 2])
    assert sobol_first_order(u, y) == pytest.approx(v / v.sum(), abs=0.02)


# ----- chunks and resume ---------------------------------------------------------------------------------
def test_resume_and_more_samples_reuse_chunks(calibrated, tmp_path):
    d = parse_uncertain(["C_psi=uniform:5:40", "M_s=uniform:600:1100"], P)
    kw = dict(chunk_size=CHUNK, progress=False, out_dir=tmp_path / "c", load_rule=True)
    speeds = np.linspace(5.0, 60.0, 12)
    a = risk(calibrated, d, speeds, samples=300, **kw, model=MODEL)
    b = risk(calibrated, d, speeds, samples=300, **kw, model=MODEL)
    assert (a.chunks_computed, b.chunks_computed, b.chunks_reused) == (3, 0, 3)
    assert np.array_equal(a.unstable_counts, b.unstable_counts) and a.drivers == b.drivers
    c = risk(calibrated, d, speeds, samples=384, **kw, model=MODEL)  # the third chunk, used in full now
    assert (c.chunks_computed, c.chunks_reused) == (0, 3)
    fresh = risk(calibrated, d, speeds, samples=384, chunk_size=CHUNK, progress=False, load_rule=True, model=MODEL)
    assert np.array_equal(c.unstable_counts, fresh.unstable_counts)
    with pytest.raises(ArgumentError, match="different settings: seed"):
        risk(calibrated, d, speeds, samples=100, seed=9, **kw, model=MODEL)


def test_bad_bins_refused_before_the_store_is_touched(calibrated, tmp_path):
    """`bins` is checked with the other arguments: a bad value leaves no directory, lock or metadata behind."""
    d = parse_uncertain(["C_psi=uniform:5:40"], P)
    out = tmp_path / "never"
    with pytest.raises(ArgumentError, match="bins") as exc:
        risk(calibrated, d, [20.0], samples=10, bins=1, progress=False, out_dir=out, model=MODEL)
    assert exc.value.key == "bins"
    assert not out.exists() or not any(out.iterdir())


def test_target_ci_keeps_drawing(calibrated):
    d = parse_uncertain(["C_psi=uniform:5:40"], P)
    r = risk(calibrated, d, [V_TEST], samples=100, chunk_size=CHUNK, target_ci=0.05, progress=False, model=MODEL)
    assert r.stopped_by == "target_ci" and r.widest_ci <= 0.05 and r.samples > 100
    assert r.samples % CHUNK == 0
    fewer = risk(calibrated, d, [V_TEST], samples=r.samples - CHUNK, chunk_size=CHUNK, progress=False, model=MODEL)
    assert fewer.widest_ci > 0.05  # one chunk fewer does not reach it


# ----- command line ---------------------------------------------------------------------------------------
def test_cli_json_contract(tmp_path, capsys):
    rc = main(["risk", "--preset", "paper-calibrated", "--load-rule", "--uncertain", "C_psi=uniform:5:40",
               "--uncertain", "M_s=truncnormal:850:150:600:1100", "--samples", "500", "--n-v", "12",
               "--chunk-size", "128", "--v-min", "5", "--v-max", "60", "--out", str(tmp_path / "r"), "--json",
               "--no-progress"])
    out = capsys.readouterr().out
    assert rc == 0
    data = json.loads(out)
    assert list(data) == ["speeds_mps", "p_unstable", "ci95_low", "ci95_high", "samples", "drivers"]
    assert data["samples"] == 500 and len(data["p_unstable"]) == 12 and set(data["drivers"]) == {"C_psi", "M_s"}
    assert all(lo <= p <= hi for lo, p, hi in zip(data["ci95_low"], data["p_unstable"], data["ci95_high"]))
    rows = (tmp_path / "r" / "risk.csv").read_text().splitlines()
    assert len(rows) == 13 and rows[0].startswith("speed [m/s]")
    assert (tmp_path / "r" / "risk.png").stat().st_size > 0


@pytest.mark.parametrize("argv,needle", [
    ([], "--uncertain"),
    (["--uncertain", "C_psi=beta:1:2"], "unknown distribution 'beta'"),
    (["--uncertain", "C_psi=uniform:1"], "--uncertain"),
    (["--uncertain", "Cpsi=uniform:1:2"], "did you mean 'C_psi'"),
    (["--uncertain", "C_psi=uniform:-5:2"], "C_psi = -5"),
    (["--uncertain", "C_psi=uniform:1:2", "--samples", "0"], "--samples"),
    (["--uncertain", "C_psi=uniform:1:2", "--target-ci", "2"], "--target-ci"),
    (["--uncertain", "C_psi=uniform:1:2", "--measure", "amplitude"], "--limit"),
    (["--uncertain", "C_psi=uniform:1:2", "--limit", "0.1"], "--limit"),
    (["--uncertain", "C_psi=uniform:1:2", "--v-min", "0"], "--v-min"),
    (["--uncertain", "F_z=uniform:8000:9000", "--load-rule"], "--load-rule"),
])
def test_cli_bad_input_is_one_line(tmp_path, capsys, argv, needle):
    out = tmp_path / "x"
    rc = main(["risk", "--out", str(out), "--no-progress", "--n-v", "3"] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err and err.count("\n") == 1, err
    assert not (out / "risk.json").exists()


# ----- design under uncertainty ----------------------------------------------------------------------------
@pytest.mark.parametrize("argv,needle", [
    (["--max-risk", "1e-3"], "--uncertain"),
    (["--max-risk", "2", "--uncertain", "K_psi=lognormal:32597:0.05"], "--max-risk"),
    (["--max-risk", "1e-3", "--uncertain", "K_psi=lognormal:32597:0.05", "--fz-min", "8000", "--fz-max", "9000"],
     "--fz-min"),
    (["--uncertain", "K_psi=lognormal:32597:0.05"], "only with --max-risk"),
    (["--max-risk", "1e-3", "--uncertain", "K_psi=lognormal:32597:0.05", "--samples", "100"], "--samples"),
])
def test_tune_damper_risk_refusals(capsys, argv, needle):
    rc = main(["tune-damper", "--preset", "paper-calibrated", "--load-rule"] + argv)
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and "Traceback" not in err and err.count("\n") == 1, err


@pytest.mark.slow
def test_tune_damper_risk_is_minimal_and_below_the_level(calibrated):
    from shimmy_jax import tune_damper_risk

    d = parse_uncertain(["C_psi=uniform:13.77:16.84", "K_psi=lognormal:32597:0.05", "M_s=uniform:675:825"], P)
    r = tune_damper_risk(
        calibrated, d, 1.0, 80.0, max_risk=1e-3, samples=4000, load_rule=True, criterion="upper", model=MODEL,
    )
    assert r.converged and r.verified and r.ci95[1] <= 1e-3
    counts = dict(r.evaluations)
    below = [c for c, p in counts.items() if c < r.C_psi]
    assert below and counts[max(below)] > 0  # just below the answer some sample shimmies: the answer is minimal
    assert max(below) >= r.C_psi * (1 - 2e-3)
    # Independent of the tuning's own bookkeeping: the risk run at the tuned nominal (C_psi draws scaled).
    scale = r.C_psi / d[0].median
    lo, hi = 13.77 * scale, 16.84 * scale
    check = risk(
        calibrated.replace(C_psi=r.C_psi), [Uncertain("C_psi", "uniform", (lo, hi))] + d[1:],
        np.linspace(1.0, 80.0, 100), samples=4000, load_rule=True, progress=False, model=MODEL,
    )
    assert check.p_any <= 1e-3


def test_amplitude_measure_matches_a_direct_sweep(calibrated):
    """The amplitude measure counts exactly the runs of a direct sweep of the same sets whose amplitude exceeds
    the limit."""
    from shimmy_jax.design._uncertain import draw_uniforms
    from shimmy_jax.design.risk._samples import draw_params

    d = parse_uncertain(["C_psi=uniform:5:40"], P)
    speeds = np.array([10.0, 25.0, 60.0])
    opts = dict(t_final=1.0, window=0.3)
    r = risk(
        calibrated, d, speeds, samples=16, chunk_size=16, measure="amplitude", limit=0.01, sweep_options=opts,
        progress=False, model=MODEL,
    )
    batch = draw_params(calibrated, d, draw_uniforms(0, 0, 16, 1))
    amp = sj.sweep(batch, speeds, model=MODEL, progress=False, **opts).amplitude_rad[:, 0, :]
    assert np.array_equal(r.unstable_counts, np.sum(amp > 0.01, axis=1))
    assert 0 < r.unstable_counts[1] < 16  # the band: some shimmy at 25 m/s, not all


def test_other_commands_say_they_ignore_the_uncertain_table(tmp_path, capsys):
    """Only `risk` and `tune-damper --max-risk` draw from a file's [uncertain] table; `stability` runs the
    nominal gear and warns that it does (no table is ignored silently)."""
    f = tmp_path / "gear.toml"
    f.write_text('C_psi = 15.0\n\n[uncertain]\nC_psi = "uniform:10:20"\n', encoding="utf-8")
    assert main(["stability", "--params", str(f), "--json"]) == 0
    out, err = capsys.readouterr()
    assert "unstable_intervals_mps" in json.loads(out)
    assert "[uncertain] table" in err and "nominal values" in err


def test_sample_counts_refused_with_their_range(calibrated):
    """An absurd sample count is refused up front, naming `samples` and its range; `max_samples` (the
    cap of `target_ci`'s draws) does not limit a run without a target."""
    d = sj.parse_uncertain(["C_psi=uniform:10:20"], sj.NLG5Params)
    with pytest.raises(ArgumentError, match=r"samples = 1000000001 .*<= 1000000000"):
        risk(calibrated, d, [V_TEST], samples=10**9 + 1, progress=False, model=MODEL)
    r = risk(calibrated, d, [V_TEST], samples=40, max_samples=10, chunk_size=CHUNK, progress=False, model=MODEL)
    assert r.samples == 40


_DEVICES_SCRIPT = """
import sys
import jax
jax.config.update("jax_num_cpu_devices", 4)
import numpy as np
import shimmy_jax as sj
from shimmy_jax.design.risk._risk import risk
from shimmy_jax.design._uncertain import parse_uncertain

cal = sj.preset("paper-calibrated").with_load_rule()
d = parse_uncertain(["C_psi=uniform:5:40", "M_s=uniform:600:1100"], sj.NLG5Params)
speeds = np.linspace(5.0, 60.0, 12)
out = {}
for n in (3, 1):  # 3 devices: 100-sample chunks padded to a whole number of sets per device
    r = risk(
        cal, d, speeds, samples=250, chunk_size=100, load_rule=True, progress=False, devices=jax.devices()[:n],
        out_dir=sys.argv[2] if n == 3 else None, model=sj.NLG5(),
    )
    out[f"counts-{n}"], out[f"drivers-{n}"] = r.unstable_counts, np.array(list(r.drivers.values()))
again = risk(
    cal, d, speeds, samples=250, chunk_size=100, load_rule=True, progress=False, devices=jax.devices()[:2],
    out_dir=sys.argv[2], model=sj.NLG5(),
)
out["reused"] = np.array([again.chunks_computed, again.chunks_reused])
for n in (2, 1):
    r = risk(
        cal, parse_uncertain(["C_psi=uniform:5:40"], sj.NLG5Params), [10.0, 25.0], samples=6, chunk_size=6,
        measure="amplitude", limit=0.01, sweep_options=dict(t_final=0.6, window=0.2), progress=False,
        devices=jax.devices()[:n], model=sj.NLG5(),
    )
    out[f"amplitude-{n}"] = r.unstable_counts
np.savez(sys.argv[1], **out)
"""


@pytest.mark.slow
def test_risk_on_several_devices_equals_one_device(run_script):
    """On 3 of 4 CPU devices (a subprocess: the device count is set before JAX starts) the counts and the
    drivers are those of one device; chunks stored on 3 devices are reused on 2; the amplitude measure
    on 2 devices counts the same runs."""
    z = run_script(_DEVICES_SCRIPT)
    np.testing.assert_array_equal(z["counts-3"], z["counts-1"])
    assert 0 < z["counts-1"].max() < 250  # some sets shimmy somewhere, not all
    np.testing.assert_allclose(z["drivers-3"], z["drivers-1"], rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(z["reused"], [0, 3])
    np.testing.assert_array_equal(z["amplitude-2"], z["amplitude-1"])


def test_bad_devices_refused(calibrated):
    d = parse_uncertain(["C_psi=uniform:5:40"], P)
    for bad in ([], ["cpu:0"]):
        with pytest.raises(ArgumentError, match="devices"):
            risk(calibrated, d, [20.0], samples=10, progress=False, devices=bad, model=MODEL)
