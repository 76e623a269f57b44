"""Runway profiles: roughness statistics, reproducibility, smoothness, measured profiles.

Targets come from the spec's PSD, written out here independently of the package:
S(Omega) = sigma_r^2 alpha_r / (pi (alpha_r^2 + Omega^2)), two-sided, Omega in rad/m.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.signal
import scipy.stats

import shimmy_jax as sj

SIGMA, ALPHA = 0.032, 0.127
BAND = (2 * math.pi / 500.0, 2 * math.pi / 0.25)


def psd(omega):
    return SIGMA**2 * ALPHA / (math.pi * (ALPHA**2 + omega**2))


def band_variance(lo, hi):
    """Variance of the band lo <= |Omega| <= hi, by numerical quadrature of the PSD."""
    return 2 * scipy.integrate.quad(psd, lo, hi, limit=200)[0]


def test_psd_integrates_to_sigma_squared():
    assert 2 * scipy.integrate.quad(psd, 0, np.inf)[0] == pytest.approx(SIGMA**2, rel=1e-10)
    np.testing.assert_allclose(sj.roughness_psd([0.0, 1.0]), [psd(0.0), psd(1.0)], rtol=1e-14)


def test_defaults_and_captured_share():
    rough = sj.RoughRunway()
    assert (rough.sigma_r, rough.alpha_r, rough.n_harmonics) == (SIGMA, ALPHA, 128)
    assert (rough.omega_min, rough.omega_max) == pytest.approx(BAND, rel=1e-15)
    share = band_variance(*BAND) / SIGMA**2
    assert rough.variance_share == pytest.approx(share, rel=1e-9)
    assert share == pytest.approx(0.934, abs=5e-4)  # the share docs/sweeps.md quotes
    omegas, amps = rough.harmonics()
    assert 0.5 * np.sum(amps**2) == pytest.approx(SIGMA**2 * share, rel=1e-12)
    assert np.all(np.diff(omegas) > 0) and BAND[0] < omegas[0] and omegas[-1] < BAND[1]


def test_ensemble_variance_within_statistical_bound():
    """q at 16 points 100 m apart (correlation exp(-alpha_r 100 m) < 1e-5), 1024 realisations:
    the sample variance is within 4 standard errors (Gaussian: var * sqrt(2 / n), an upper bound
    for a sum of random-phase cosines, whose kurtosis is below 3) of sigma_r^2 x share."""
    rough = sj.RoughRunway()
    keys = jax.random.split(jax.random.key(11), 1024)
    xs = jnp.arange(16) * 100.0 + 3.7
    q = jax.vmap(lambda k: rough.realise(k).profile(xs)[0])(keys)
    samples = np.asarray(q).ravel()
    target = band_variance(*BAND)
    assert abs(np.mean(samples)) < 4 * math.sqrt(target / samples.size)
    assert abs(np.mean(samples**2) - target) < 4 * target * math.sqrt(2 / samples.size)


def test_psd_of_long_profiles_matches_target():
    """Welch PSD of 16 profiles of 4 km. In bands made of whole harmonic bins (the documented
    log-equal bins) the power equals the PSD's integral up to window leakage (1 %), wherever the
    lines fall inside their bins; in octave bands up to the share of the bin that straddles
    each edge (10 %)."""
    rough = sj.RoughRunway()
    dx = 0.05
    table = rough.tabulate(jax.random.split(jax.random.key(5), 16), 4000.0, dx)
    f, P = scipy.signal.welch(np.asarray(table.q), fs=1 / dx, nperseg=16384, axis=-1)
    omega = 2 * np.pi * f
    power = P.mean(axis=0) * (f[1] - f[0])  # variance per frequency bin (one-sided)
    edges = BAND[0] * (BAND[1] / BAND[0]) ** (np.arange(0, 129, 8) / 128)
    checked = 0
    for lo, hi in zip(edges[:-1], edges[1:]):
        if lo < 0.3:
            continue  # the window's resolution (0.008 rad/m) blurs bin edges below
        est = power[(omega >= lo) & (omega < hi)].sum()
        assert est == pytest.approx(band_variance(lo, hi), rel=0.01), (lo, hi)
        checked += 1
    assert checked >= 8
    for lo in 2.0 ** np.arange(-4, 4):
        est = power[(omega >= lo) & (omega < 2 * lo)].sum()
        assert est == pytest.approx(band_variance(lo, 2 * lo), rel=0.10), lo


BIN_EDGES = BAND[0] * (BAND[1] / BAND[0]) ** (np.arange(129) / 128)  # the documented log-equal bins


@functools.lru_cache(maxsize=1)
def _ensemble_periodogram(n_realisations=64, length=2000.0, dx=0.05, seed=21):
    """Two-sided periodogram, m^2/(rad/m), of `n_realisations` profiles of `length` m sampled every
    `dx` m, one row per realisation: P(Omega_m) = dx / (2 pi sum w^2) |sum_n w_n q_n exp(-i Omega_m n dx)|^2
    with a periodic Hann window w (its side lobes fall as Omega^-6, so the 10^4:1 range of the PSD
    leaks nothing measurable), Omega_m = 2 pi m / (N dx); its sum over all m times 2 pi / (N dx) is the
    windowed variance. Returns (Omega, P)."""
    n = int(round(length / dx))
    keys = jax.random.split(jax.random.key(seed), n_realisations)
    q = np.asarray(sj.RoughRunway().tabulate(keys, length, dx).q)[:, :n]
    w = scipy.signal.windows.hann(n, sym=False)
    spec = np.fft.rfft(q * w, axis=-1)
    return 2 * np.pi * np.fft.rfftfreq(n, dx), dx / (2 * np.pi * np.sum(w**2)) * np.abs(spec) ** 2


@pytest.mark.parametrize("omega0", [0.05, 0.1, 0.3, 1.0, 3.0, 10.0, 15.0])
def test_ensemble_psd_is_continuous_and_matches_target(omega0):
    """The ensemble-average periodogram equals S(Omega) everywhere in the band, not only on average
    over the harmonic bins.

    A single profile has one line per harmonic bin, so the power in a band narrower than a bin is
    a count of lines, not a chi-square variable: the statistic is the periodogram summed over 16
    half-bin-wide bands (in log Omega) centred on omega0 r^j, j = -8..7, r = the bins' ratio, i.e.
    at omega0's place inside 16 consecutive bins, over 64 profiles of 2 km. The expected count of
    lines in it is 16 x 64 / 2 = 512, so its relative standard error is about
    sqrt((1 - 1/2) / 512) = 3 % (less where the window's resolution, 2 pi / 2 km = 0.003 rad/m,
    spreads a line over several bands). The 64 realisations are independent, so the test compares
    the mean with S summed over the same periodogram bins within 4 standard errors estimated from
    the 64 per-profile values, and requires that standard error to be below 5 %. Harmonics fixed at
    the bins' geometric centres fail it from 0.1 to 15 rad/m (ratio 0.83, 1.82, 1.79, 0.0005, 2.00
    and 1.98 at 0.1, 0.3, 1, 3, 10 and 15 rad/m: all lines inside or all outside the bands) and pass
    at 0.05 rad/m, where the bins are as narrow as the resolution."""
    omega, P = _ensemble_periodogram()
    h = math.log(BAND[1] / BAND[0]) / 128
    k0 = math.floor(math.log(omega0 / BAND[0]) / h)
    rho = math.log(omega0 / BAND[0]) / h - k0  # omega0's place inside its bin, 0..1
    sel = np.zeros(omega.shape, bool)
    for k in range(k0 - 8, k0 + 8):
        lo, hi = BAND[0] * math.exp((k + rho - 0.25) * h), BAND[0] * math.exp((k + rho + 0.25) * h)
        sel |= (omega >= lo) & (omega < hi)
    ratio = P[:, sel].sum(axis=1) / psd(omega[sel]).sum()
    mean, se = ratio.mean(), ratio.std(ddof=1) / math.sqrt(ratio.size)
    assert se < 0.05, (omega0, mean, se)
    assert abs(mean - 1) < 4 * se, (omega0, mean, se)


def _bin_cdf(omega, lo, hi):
    """CDF on [lo, hi) of the density proportional to the PSD, by quadrature of `psd`."""
    return np.array([scipy.integrate.quad(psd, lo, w)[0] for w in np.atleast_1d(omega)]) \
        / scipy.integrate.quad(psd, lo, hi)[0]


def test_wavenumbers_lie_in_their_bins_and_carry_the_bins_variance():
    rough = sj.RoughRunway()
    np.testing.assert_allclose(rough.bin_edges(), BIN_EDGES, rtol=1e-13)
    centres, amps = rough.harmonics()
    assert np.all((BIN_EDGES[:-1] < centres) & (centres < BIN_EDGES[1:]))
    np.testing.assert_allclose(0.5 * amps**2, [band_variance(lo, hi) for lo, hi in zip(BIN_EDGES[:-1], BIN_EDGES[1:])],
                               rtol=1e-9)
    keys = jax.random.split(jax.random.key(3), 256)
    lanes = jax.vmap(rough.realise)(keys)
    om = np.asarray(lanes.omegas)
    assert om.shape == np.asarray(lanes.phases).shape == (256, 128)
    assert np.all((BIN_EDGES[:-1] <= om) & (om <= BIN_EDGES[1:]))
    np.testing.assert_array_equal(om, np.asarray(jax.vmap(rough.wavenumbers)(keys)))
    assert len(np.unique(om[:, 60])) == 256  # drawn per realisation, not fixed
    np.testing.assert_allclose(np.asarray(lanes.variance), SIGMA**2 * rough.variance_share, rtol=1e-12)
    ph = np.asarray(lanes.phases).ravel()
    assert ph.min() >= 0 and ph.max() < 2 * np.pi
    assert scipy.stats.kstest(ph / (2 * np.pi), "uniform").pvalue > 1e-3


def test_wavenumbers_follow_the_psd_inside_their_bins():
    """Kolmogorov-Smirnov against the CDF of the PSD-proportional density (quadrature here): wide
    bins (4 harmonics, 6.7:1 each), where the density changes 14:1 to 44:1 across the upper three and
    a uniform or log-uniform draw is rejected, and the default 128 bins pooled (each draw mapped through
    its bin's CDF). The phases are independent of the wavenumbers (correlation within 4 / sqrt(n))."""
    keys = jax.random.split(jax.random.key(8), 2000)
    wide = sj.RoughRunway(n_harmonics=4)
    om = np.asarray(jax.vmap(wide.wavenumbers)(keys))
    edges = BAND[0] * (BAND[1] / BAND[0]) ** (np.arange(5) / 4)
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        x = om[:, k]
        assert scipy.stats.kstest(x, lambda w, lo=lo, hi=hi: _bin_cdf(w, lo, hi)).pvalue > 1e-3, k
        if k >= 1:  # bin 0 (0.013-0.084 rad/m) lies below alpha_r: the density changes only 1.4:1 there
            assert scipy.stats.kstest(x, "uniform", args=(lo, hi - lo)).pvalue < 1e-6, k
            assert scipy.stats.kstest(np.log(x), "uniform", args=(np.log(lo), np.log(hi / lo))).pvalue < 1e-6, k

    rough = sj.RoughRunway()
    lanes = jax.vmap(rough.realise)(keys[:64])
    om, ph = np.asarray(lanes.omegas), np.asarray(lanes.phases)
    u = np.concatenate([_bin_cdf(om[:, k], lo, hi) for k, (lo, hi) in enumerate(zip(BIN_EDGES[:-1], BIN_EDGES[1:]))])
    assert scipy.stats.kstest(u, "uniform").pvalue > 1e-3
    v = np.concatenate([ph[:, k] for k in range(128)]) / (2 * np.pi)
    assert abs(np.corrcoef(u, v)[0, 1]) < 4 / math.sqrt(u.size)


def test_same_seed_same_profile_bit_for_bit():
    rough = sj.RoughRunway()
    xs = jnp.linspace(0.0, 300.0, 1001)
    a = rough.realise(jax.random.fold_in(jax.random.key(7), 3)).profile(xs)
    b = rough.realise(jax.random.fold_in(jax.random.key(7), 3)).profile(xs)
    c = rough.realise(jax.random.fold_in(jax.random.key(7), 4)).profile(xs)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    np.testing.assert_array_equal(np.asarray(a[1]), np.asarray(b[1]))
    assert not np.allclose(np.asarray(a[0]), np.asarray(c[0]))
    wa = rough.realise(jax.random.fold_in(jax.random.key(7), 3))
    wb = rough.realise(jax.random.fold_in(jax.random.key(7), 3))
    wc = rough.realise(jax.random.fold_in(jax.random.key(7), 4))
    np.testing.assert_array_equal(np.asarray(wa.omegas), np.asarray(wb.omegas))
    np.testing.assert_array_equal(np.asarray(wa.phases), np.asarray(wb.phases))
    assert np.all(np.asarray(wa.omegas) != np.asarray(wc.omegas))
    keys = jax.vmap(lambda r: jax.random.fold_in(jax.random.key(7), r))(jnp.arange(5, dtype=jnp.uint32))
    t1 = rough.tabulate(keys, 50.0)
    t2 = rough.tabulate(keys[2:4], 50.0)
    np.testing.assert_array_equal(np.asarray(t1.q[3]), np.asarray(t2.q[1]))


def test_slope_is_derivative_of_height():
    rw = sj.RoughRunway().realise(jax.random.key(2))
    xs = jnp.linspace(1.0, 200.0, 4001)
    h = 1e-5
    q, dq = rw.profile(xs)
    fd = (rw.profile(xs + h)[0] - rw.profile(xs - h)[0]) / (2 * h)
    np.testing.assert_allclose(np.asarray(dq), np.asarray(fd), atol=1e-7 * float(jnp.std(dq)))
    assert float(jnp.std(q)) > 0.01  # a real profile, not zeros


def test_tabulated_matches_harmonic_sum():
    rough = sj.RoughRunway()
    keys = jax.random.split(jax.random.key(9), 3)
    table = rough.tabulate(keys, 250.0, dx=0.02)
    assert table.length >= 250.0
    xs = jnp.asarray(np.random.default_rng(0).uniform(0.0, 250.0, 20000))
    for r in range(3):
        q, dq = jax.vmap(rough.realise(keys[r]).profile)(xs)
        qt, dqt = jax.vmap(table.select(r).profile)(xs)
        assert float(jnp.max(jnp.abs(qt - q))) < 1e-7 * float(jnp.std(q))
        assert float(jnp.max(jnp.abs(dqt - dq))) < 1e-5 * float(jnp.std(dq))
        nodes = jnp.arange(200) * 0.02
        np.testing.assert_allclose(np.asarray(table.q[r, :200]),
                                   np.asarray(rough.realise(keys[r]).profile(nodes)[0]), rtol=0, atol=1e-15)


def test_tabulated_is_twice_continuously_differentiable_at_nodes():
    table = sj.RoughRunway().tabulate(jax.random.split(jax.random.key(1), 1), 10.0, dx=0.1)
    rw = table.select(0)
    eps = 1e-12
    for x in (2.0, 5.0):  # nodes
        left, right = rw.profile(x - eps), rw.profile(x + eps)
        assert float(left[0]) == pytest.approx(float(right[0]), abs=1e-12)
        assert float(left[1]) == pytest.approx(float(right[1]), abs=1e-9)


@pytest.mark.parametrize("kw,match", [
    (dict(sigma_r=0.0), "sigma_r"), (dict(alpha_r=-1.0), "alpha_r"), (dict(omega_min=0.0), "omega_min"),
    (dict(omega_min=2.0, omega_max=1.0), "omega_max"), (dict(n_harmonics=0), "n_harmonics"),
    (dict(n_harmonics=2.5), "n_harmonics"),
])
def test_rough_runway_refuses_bad_settings(kw, match):
    with pytest.raises(sj.ArgumentError, match=match):
        sj.RoughRunway(**kw)


# ----- measured profiles ------------------------------------------------------------------------
def _write(tmp_path, text, name="profile.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_measured_profile_interpolates_points_smoothly(tmp_path):
    x = np.linspace(0.0, 50.0, 101)
    h = 0.01 * np.sin(0.7 * x) + 0.002 * x
    lines = ["distance [m],height [m]"] + [f"{float(a)!r},{float(b)!r}" for a, b in zip(x, h)]
    rw = sj.MeasuredRunway.from_csv(_write(tmp_path, "\n".join(lines) + "\n"))
    assert rw.length == 50.0
    q, dq = jax.vmap(rw.profile)(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(q), h, rtol=0, atol=1e-15)
    # Between the points: close to the underlying smooth curve, slope continuous at the knots.
    xm = jnp.linspace(0.3, 49.7, 997)
    qm, dqm = jax.vmap(rw.profile)(xm)
    truth = 0.01 * np.sin(0.7 * np.asarray(xm)) + 0.002 * np.asarray(xm)
    assert np.max(np.abs(np.asarray(qm) - truth)) < 2e-4
    for knot in (10.0, 25.5):
        lo, hi = rw.profile(knot - 1e-9), rw.profile(knot + 1e-9)
        assert float(lo[1]) == pytest.approx(float(hi[1]), abs=1e-6)
    fd = (jax.vmap(rw.profile)(xm + 1e-6)[0] - jax.vmap(rw.profile)(xm - 1e-6)[0]) / 2e-6
    np.testing.assert_allclose(np.asarray(dqm), np.asarray(fd), atol=1e-8)


@pytest.mark.parametrize("text,match", [
    ("0,0\n", "at least 2 rows"),
    ("0,0\n1,0.1\n1,0.2\n", "strictly increasing"),
    ("0,0\n1,abc\n", "row 2"),
    ("0,0\n1,nan\n", "finite"),
    ("0\n1\n", "row 2"),
])
def test_measured_profile_refuses_bad_files(tmp_path, text, match):
    with pytest.raises(sj.ArgumentError, match=match):
        sj.MeasuredRunway.from_csv(_write(tmp_path, text))


def test_measured_profile_missing_file(tmp_path):
    with pytest.raises(sj.ArgumentError, match="readable"):
        sj.MeasuredRunway.from_csv(tmp_path / "none.csv")


def test_tabulated_cells_reproduce_the_node_values_and_slopes():
    """The cells' power-basis quintics (what a lane reads, one gather per evaluation) pass through the
    tabulated node heights and slopes: at every node of three realisations, to rounding (a node may
    be evaluated as the end of the cell before it)."""
    rough = sj.RoughRunway()
    table = rough.tabulate(jax.random.split(jax.random.key(4), 3), 40.0, dx=0.02)
    nodes = jnp.arange(table.q.shape[-1] - 1) * table.dx
    for r in range(3):
        q, dq = jax.vmap(table.select(r).profile)(nodes)
        np.testing.assert_allclose(np.asarray(q), np.asarray(table.q[r, :-1]), rtol=0, atol=2e-15)
        np.testing.assert_allclose(np.asarray(dq), np.asarray(table.dq[r, :-1]), rtol=0, atol=1e-12)
    assert table.cells.shape == (3, table.q.shape[-1] - 1, 6)
