"""The one-page report of `shimmy-jax reproduce`."""

from __future__ import annotations

import platform
import time

__all__ = ["write_report"]


def _conclusions(findings: dict) -> list[tuple[str, str, str]]:
    """The paper's Section 5 conclusions, each with a verdict and its evidence."""
    rows = []
    f4 = findings.get("fig4_amplitude_vs_speed", {})
    tr = findings.get("time_responses", {})
    if f4:
        b750, b1000 = f4.get("band_750"), f4.get("band_1000")
        if b750 and b1000:
            w750, w1000 = b750[1] - b750[0], b1000[1] - b1000[0]
            rows.append(("1. The critical velocity region widens when M_s increases.",
                         "holds" if w1000 > w750 else "does not hold",
                         f"unstable band {b750[0] * 3.6:.1f}-{b750[1] * 3.6:.1f} km/h for 750 kg, "
                         f"{b1000[0] * 3.6:.1f}-{b1000[1] * 3.6:.1f} km/h for 1000 kg (eigenvalues, F_z = M_s g)"))
        a750, a1000 = f4.get("peak_flat_750"), f4.get("peak_flat_1000")
        if a750 is not None and a1000 is not None:
            rows.append(("2. The shimmy amplitude increases with M_s.",
                         "holds" if a1000 > a750 else "does not hold",
                         f"peak steady amplitude on the flat runway {a750:.4f} rad (750 kg), "
                         f"{a1000:.4f} rad (1000 kg)"))
        ratios = []
        for m in ("750", "1000"):
            rf, rr = f4.get(f"peak_flat_{m}"), f4.get(f"peak_rough_{m}")
            if rf and rr is not None:
                ratios.append((m, rf, rr, rr / rf))
        if ratios:
            strong = all(r > 1.5 for *_, r in ratios)
            some = all(r > 1.05 for *_, r in ratios)
            lows = [(m, f4.get(f"band_flat_sim_{m}"), f4.get(f"band_rough_sim_{m}")) for m in ("750", "1000")]
            edge = "; ".join(f"{m} kg: onset {bf[0] * 3.6:.0f} km/h flat, {br[0] * 3.6:.0f} km/h rough"
                             for m, bf, br in lows if bf and br)
            rows.append(("3. The amplitude increases dramatically on the rough runway (the band moves little).",
                         "holds" if strong else ("partly holds" if some else "does not hold"),
                         "peak mean amplitude flat -> rough: "
                         + "; ".join(f"{m} kg {rf:.3f} -> {rr:.3f} rad (x{r:.2f})" for m, rf, rr, r in ratios)
                         + f" (paper: x3.3 and x1.33). Shimmy onset in the runs: {edge}; above the upper edge the "
                         "rough runway keeps forcing psi (no upper edge is visible in the rough runs)"))
    if tr:
        flat_ok = (not tr["30kmh_flat"]["growing"]) and tr["100kmh_flat"]["growing"]
        r30, r100 = tr["30kmh_rough"]["psi_last_0.5s"], tr["100kmh_rough"]["psi_last_0.5s"]
        rough_ok = r30 < 0.25 * r100
        verdict = "holds" if flat_ok and rough_ok else ("holds on the flat runway" if flat_ok else "does not hold")
        rows.append(("4. Responses decay in the stable region and diverge in the unstable region.", verdict,
                     "M_s = 1000 kg, max|psi| over the first 0.25 s -> the last 0.5 s: "
                     + "; ".join(f"{k.replace('kmh_', ' km/h, ')}: {v['psi_first_0.25s']:.3g} -> "
                                 f"{v['psi_last_0.5s']:.3g} rad" for k, v in tr.items())
                     + ". On the rough runway the stable speed shows a forced vibration that does not decay to "
                     f"zero but stays {r100 / max(r30, 1e-300):.0f}x below the shimmy at 100 km/h"))
        rows.append(("5. Phase portraits spiral inwards when stable and outwards when unstable (onto a limit cycle).",
                     "holds" if flat_ok else "does not hold",
                     "flat runway: the 30 km/h portrait spirals in to the origin, the 100 km/h one out onto the limit "
                     "cycle that the cubic tire law bounds (time-response figures; the limit-cycle branch is in "
                     "the Fig. 4 section)"))
    rows.append(("6. Fatigue life improves if the aircraft stays below the critical speed.",
                 "not checked", "a design recommendation, not a result the model can test"))
    rows.append(("7. Future work on parameter influence and stability.", "done here",
                 "stability maps, critical-speed sensitivities, damper tuning"))
    return rows


def write_report(out, results, quick: bool) -> str:
    """Writes `out/report.md` from the studies' results; returns its text."""
    import jax

    import shimmy_jax

    lines = [
        "# shimmy_jax: the paper reproduced and extended",
        "",
        f"shimmy_jax {shimmy_jax.__version__}, JAX {jax.__version__} on {platform.machine()} "
        f"({jax.default_backend()}), {time.strftime('%Y-%m-%d %H:%M')}"
        + (", quick mode (reduced sizes: smoke test, not the reported numbers)" if quick else "") + ".",
        "",
        "Every number below was computed by this run. The model is the reference form of the five-DOF nose gear "
        "(docs/model.md); the paper's Table 1 as printed is stable at every speed (see the critical-speed "
        "table), so the reproduction uses the calibrated preset `paper-calibrated` (docs/calibration.md), "
        "which has the paper's unstable bands, and each section says which gear it uses.",
        "",
        "| study | wall time [s] |",
        "|---|---|",
    ]
    lines += [f"| {r.name} | {r.seconds:.1f} |" for r in results]
    lines.append("")
    for r in results:
        lines += [f"## {r.title}", "", r.markdown.strip(), ""]
    findings = {r.name: r.findings for r in results}
    lines += ["## The paper's conclusions (Section 5), checked", "",
              "| conclusion | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {c} | **{v}** | {e} |" for c, v, e in _conclusions(findings)]
    lines.append("")
    text = "\n".join(lines)
    (out / "report.md").write_text(text, encoding="utf-8")
    return text
