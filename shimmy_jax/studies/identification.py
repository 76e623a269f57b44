"""Study `identification`: the gear's parameters recovered from noisy time histories, with intervals.

Records of the standard shimmying case (Table 1 with K_psi = 20 kN m/rad, C_psi = 15 N m s/rad,
M_s = 750 kg, F_z = M_s g) are made by `simulate` at rtol 1e-10 (the production solve, not the
identification kernel), plus Gaussian noise, and fitted by `identify` from a start off in every free
key. Quick: one record at 30 m/s, K_psi alone from 7.5 % off, the rest start, single shooting. Full:
records at 20, 40 (inside the band) and 65 m/s (outside), K_psi, C_psi, sigma and c1 from 15 % off,
the staged multiple-shooting fit (single shooting alone is `benchmarks/bench_identify.py --single`).
The tests (tests/design, tests/cli) fit records from an independent NumPy solver instead.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._common import StudyResult, write_csv

NAME = "identification"
TITLE = "Identification from measured time histories"

TRUTH = dict(K_psi=20000.0, C_psi=15.0, M_s=750.0)


def _record(sj, params, V, psi0, t_final, rate, noise, seed):
    run = sj.simulate(params, V, t_final=t_final, dt_save=1.0 / rate, psi0=psi0, rtol=1e-10, atol=1e-12)
    z = run["psi"] + np.random.default_rng(seed).normal(0.0, noise, run.ts.size)
    return sj.Record(t=run.ts, speed=V, channels={"psi": z}, name=f"V{V:g}")


def run(out: Path, quick: bool = False) -> StudyResult:
    import shimmy_jax as sj

    from ..plot._identification import plot_record_fit, save_figure

    t0 = time.perf_counter()
    out = Path(out)
    truth = sj.NLG5Params.defaults().replace(**TRUTH).with_load_rule()
    if quick:
        records = [_record(sj, truth, 30.0, 0.01, 0.15, 1000.0, 1e-4, 1)]
        free, off = ("K_psi",), {"K_psi": 1.075}
        cases = [("single", dict(initial="rest", method="single", noise={"psi": 1e-4}))]
    else:
        records = [_record(sj, truth, V, p0, 0.3, 500.0, 2e-4, i + 1)
                   for i, (V, p0) in enumerate([(20.0, 0.01), (40.0, 0.01), (65.0, 0.02)])]
        free, off = ("K_psi", "C_psi", "sigma", "c1"), {"K_psi": 1.15, "C_psi": 0.85, "sigma": 1.15, "c1": 0.85}
        # Single shooting alone from the same start is the benchmark's comparison (bench_identify.py --single
        # --duration 1.5): on records long enough to decide it, minutes more of the main job (docs/identification.md).
        cases = [("multiple", dict(method="multiple", rtol=1e-7, atol=1e-9))]
    start = truth.replace(**{k: float(getattr(truth, k)) * f for k, f in off.items()}).with_load_rule()
    rows, lines, findings, figures = [], [], {}, []
    for label, kw in cases:
        fit = sj.identify(records, start, free, load_rule=True, **kw)
        held = fit.covers({k: float(getattr(truth, k)) for k in free})
        findings[f"{label}_estimates"] = fit.estimates
        findings[f"{label}_held"] = held
        findings[f"{label}_converged"] = fit.converged
        for k in free:
            v = float(getattr(truth, k))
            rows.append((label, k, v, fit.estimates[k], fit.std_errors[k], fit.ci95_low[k], fit.ci95_high[k],
                         int(held[k])))
            lines.append(f"| {label} | {k} | {v:.6g} | {fit.estimates[k]:.6g} | {fit.std_errors[k]:.3g} | "
                         f"{fit.ci95_low[k]:.6g} - {fit.ci95_high[k]:.6g} | {'yes' if held[k] else 'no'} |")
        lines_fit = f"{label} shooting: {'converged' if fit.converged else 'not converged'}, {fit.iterations} steps, " \
                    f"{fit.run_s:.1f} s; residual RMS " + ", ".join(
                        f"{r} {c['psi']:.3g} rad" for r, c in fit.residual_rms.items())
        findings[f"{label}_summary"] = lines_fit
        fname = f"identification_{label}_{records[0].name}.png"
        save_figure(plot_record_fit(records[0], fit.fitted[records[0].name], title=f"{label} shooting"), out / fname)
        figures.append(fname)
    data = [write_csv(out / "identification.csv", ["method", "key", "truth", "estimate", "std error", "ci95 low",
                                                   "ci95 high", "interval holds truth"], rows).name]
    head = "| method | key | truth | estimate | std error | 95 % interval | holds truth |\n" + "|---" * 7 + "|\n"
    md = ("Records of the standard shimmying case by `simulate` (rtol 1e-10) with noise; start "
          + ", ".join(f"{k} x {f}" for k, f in off.items()) + ".\n\n"
          + head + "\n".join(line for line in lines if line.startswith("|")) + "\n\n"
          + "\n".join(findings[f"{label}_summary"] for label, _ in cases) + "\n\n"
          + "\n".join(f"![{f}]({f})" for f in figures))
    return StudyResult(NAME, TITLE, md, figures, data, findings, time.perf_counter() - t0)
