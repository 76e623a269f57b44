"""Study `risk`: the probability of shimmy of the calibrated gear under stated tolerances.

The calibrated gear (M_s = 750 kg, F_z = M_s g) with tolerances on the damper C_psi (+-10 %,
uniform), the strut stiffness K_psi (lognormal, sigma 5 %), the tire stiffness K_t (normal, 5 %)
and the load through the sprung mass M_s (uniform 675-825 kg, F_z = M_s g): the probability of
shimmy (unstable straight run) against speed with its 95 % Wilson interval, the first-order Sobol
indices of the margin, and the smallest nominal damper whose probability of shimmy over 1-80 m/s
lies below 1e-3 (quick run: 1e-2), checked by Monte Carlo.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from ..plot._base import save_figure
from ._common import StudyResult, describe, paper_params, write_csv

NAME = "risk"
TITLE = "Shimmy risk under parameter uncertainty"

def _specs(p, c_nominal=None):
    c = float(p.C_psi) if c_nominal is None else c_nominal
    return [f"C_psi=uniform:{0.9 * c!r}:{1.1 * c!r}", f"K_psi=lognormal:{float(p.K_psi)!r}:0.05",
            "K_t=normal:260000:13000", "M_s=uniform:675:825"]


def run(out: Path, quick: bool = False) -> StudyResult:
    from .. import NLG5
    from ..design._uncertain import parse_uncertain
    from ..design.risk._risk import risk
    from ..design.risk._tune import tune_damper_risk
    from ..plot._risk import plot_risk

    t0 = time.perf_counter()
    out = Path(out)
    model = NLG5()
    base = paper_params(750.0)
    specs = _specs(base)
    dists = parse_uncertain(specs, type(base))
    n, chunk, n_v = (1024, 1024, 40) if quick else (100_000, 8192, 100)
    speeds = np.linspace(1.0, 80.0, n_v)
    # One CPU device, as the command line's default for risk (XLA spreads a chunk over every core of
    # one device); its kernels are then the very executables the damper tuning below reuses.
    devices = jax.devices()[:1] if jax.default_backend() == "cpu" else None
    r = risk(base, dists, speeds, samples=n, chunk_size=chunk, load_rule=True, progress=False, model=model,
             devices=devices)
    save_figure(plot_risk(r, title=f"calibrated gear, M_s 675-825 kg, {n} samples"), out / "risk.png")
    rows = [(v, v * 3.6, int(k), r.samples, p, lo, hi) for v, k, p, lo, hi in
            zip(r.speeds_mps, r.unstable_counts, r.p_unstable, r.ci95_low, r.ci95_high)]
    data = write_csv(out / "risk.csv", ["speed [m/s]", "speed [km/h]", "samples that shimmy", "samples",
                                        "p_unstable", "ci95_low", "ci95_high"], rows).name

    level, n_check = (1e-2, 1024) if quick else (1e-3, 20_000)
    tuned = tune_damper_risk(
        base, dists, 1.0, 80.0, max_risk=level, samples=n_check, load_rule=True, n_speeds=n_v,
        surrogate_samples=128 if quick else 256, surrogate_speeds=20 if quick else 40, model=model,
    )
    i = int(np.argmax(r.p_unstable))
    ranked = sorted(r.drivers.items(), key=lambda kv: -np.nan_to_num(kv[1], nan=-1.0))
    findings = {"samples": r.samples, "p_max": float(r.p_unstable[i]), "p_max_speed_mps": float(r.speeds_mps[i]),
                "p_any": r.p_any, "drivers": r.drivers, "tuned_C_psi": tuned.C_psi, "tuned_p": tuned.p_shimmy,
                "tuned_ci95": list(tuned.ci95), "tuned_verified": tuned.verified, "max_risk": level,
                "risk_run_s": r.run_s}
    v100 = int(np.argmin(np.abs(r.speeds_mps - 100 / 3.6)))
    md = (
        f"Gear: {describe(base)}, M_s = 750 kg nominal. Tolerances (independent): "
        + ", ".join(f"`{s}`" for s in specs)
        + f" (F_z = M_s g for every sample). {r.samples} samples x {n_v} speeds, stability measure "
        f"(Routh-Hurwitz on the characteristic polynomial; docs/risk.md), {r.run_s:.1f} s.\n\n"
        f"- The probability of shimmy peaks at **{r.p_unstable[i]:.3g}** (95 % interval {r.ci95_low[i]:.3g}-"
        f"{r.ci95_high[i]:.3g}) at {r.speeds_mps[i]:.3g} m/s; at {r.speeds_mps[v100] * 3.6:.0f} km/h it is "
        f"{r.p_unstable[v100]:.3g} ({r.ci95_low[v100]:.3g}-{r.ci95_high[v100]:.3g}); "
        f"{r.p_any:.3g} of the gears shimmy somewhere in 1-80 m/s.\n"
        f"- Drivers (first-order Sobol indices of {r.drivers_measure}): "
        + ", ".join(f"{k} {v:.3f}" for k, v in ranked) + ".\n"
        f"- The smallest nominal damper whose probability of shimmy over 1-80 m/s is below {level:g} "
        f"(the tolerance of C_psi kept at +-10 %): **C_psi = {tuned.C_psi:.4g} N m s/rad** "
        f"(from {float(base.C_psi):.4g}); Monte Carlo check {tuned.p_shimmy:.3g} "
        f"(95 % interval {tuned.ci95[0]:.2g}-{tuned.ci95[1]:.2g}, {tuned.samples} samples): "
        f"{'verified' if tuned.verified else 'NOT verified'} at 95 %. Smooth surrogate start "
        f"{tuned.surrogate_C_psi:.4g}.\n\n"
        "![risk](risk.png)"
    )
    return StudyResult(NAME, TITLE, md, ["risk.png"], [data], findings, time.perf_counter() - t0)
