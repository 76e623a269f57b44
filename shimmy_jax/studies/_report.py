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
        rf, rr = f4.get("peak_flat_1000"), f4.get("peak_rough_1000")
        if rf is not None and rr is not None:
            ratio = rr / rf if rf > 0 else float("inf")
            rows.append(("3. The amplitude increases dramatically on the rough runway.",
                         "holds" if ratio > 1.5 else ("partly holds" if ratio > 1.05 else "does not hold"),
                         f"peak mean amplitude, 1000 kg: flat {rf:.4f} rad, rough {rr:.4f} rad (x{ratio:.2f}); "
                         f"the band edges move by {f4.get('edge_shift_kmh', float('nan')):.1f} km/h at most"))
    if tr:
        stable = [v for k, v in tr.items() if k.startswith("30kmh")]
        unstable = [v for k, v in tr.items() if k.startswith("100kmh")]
        ok = all(not v["growing"] for v in stable) and all(v["growing"] for v in unstable)
        rows.append(("4. Responses decay in the stable region and diverge in the unstable region.",
                     "holds" if ok else "does not hold",
                     "max|psi| over the first 0.25 s vs the last 0.5 s: "
                     + "; ".join(f"{k.replace('kmh_', ' km/h, ')}: {v['psi_first_0.25s']:.3g} -> "
                                 f"{v['psi_last_0.5s']:.3g} rad" for k, v in tr.items())))
        rows.append(("5. Phase portraits spiral inwards when stable and outwards when unstable (onto a limit cycle).",
                     "holds" if ok else "does not hold",
                     "see the phase portraits in the time-response figures; the growth is bounded by the "
                     "cubic tire law, so unstable runs settle on a limit cycle"))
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
        "table), so the reproduction uses a shimmying gear and says so in each section.",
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
