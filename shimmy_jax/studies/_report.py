"""The one-page report of `shimmy-jax reproduce`."""

from __future__ import annotations

import platform
import time

__all__ = ["write_report"]


def _conclusions(results) -> list[tuple[str, str, str]]:
    """The paper's Section 5 conclusions, each with a verdict and its evidence: those the studies checked
    (in report order), then the two no run can check."""
    rows = [row for r in results for row in r.conclusions]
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
        "| study | wall time [s] | compile [s] | run [s] | compilations |",
        "|---|---|---|---|---|",
    ]
    lines += [f"| {r.name} | {r.seconds:.1f} | {r.compile_seconds:.1f} | {r.seconds - r.compile_seconds:.1f} "
              f"| {r.compilations} |" for r in results]
    lines += [f"| total | {sum(r.seconds for r in results):.1f} | {sum(r.compile_seconds for r in results):.1f} "
              f"| {sum(r.seconds - r.compile_seconds for r in results):.1f} | {sum(r.compilations for r in results)} |",
              "", "Compile is XLA's compilation of the study's kernels (a persistent-cache load on a second run); "
              "run is the rest of its wall time: solving, tracing and files (`reproduce` draws a study's figures "
              "in the background while the next study runs, so they are in neither column)."]
    lines.append("")
    for r in results:
        lines += [f"## {r.title}", "", r.markdown.strip(), ""]
    lines += ["## The paper's conclusions (Section 5), checked", "",
              "| conclusion | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {c} | **{v}** | {e} |" for c, v, e in _conclusions(results)]
    lines.append("")
    text = "\n".join(lines)
    (out / "report.md").write_text(text, encoding="utf-8")
    return text
