"""`shimmy-jax reproduce`: every study, and the report."""

from __future__ import annotations

import sys
import time

from ._common import Output, translate_errors

__all__ = ["register"]


def _cmd_reproduce(args) -> int:
    from tqdm import tqdm

    from .. import _compile_log, studies
    from ..plot._base import background_saving
    from ..studies._report import write_report

    names = studies.available() if not args.only else [n.strip() for n in args.only.split(",") if n.strip()]
    with translate_errors({"study": "--only"}):
        mods = [studies.get(n) for n in names]
    out = Output.open(args, ["report.md"]).dir  # writable, not a file, no earlier report
    results = []
    t0 = time.perf_counter()
    bar = tqdm(mods, desc="studies", unit="study", file=sys.stderr, disable=args.no_progress)
    # Each study's figures are drawn by a figure process while the next study computes; every figure is
    # written before the report (a study's wall time in the report is then its own work, without them).
    with background_saving() as figures_written:
        for mod in bar:
            figures_written()  # a failed figure of an earlier study stops the run here, not at the end
            bar.set_postfix_str(mod.NAME)
            with _compile_log.record() as log:
                res = mod.run(out, quick=args.quick)
            res.compile_seconds, res.compilations = log.seconds(), log.count()
            results.append(res)
            tqdm.write(f"{mod.NAME}: {res.seconds:.1f} s ({res.compile_seconds:.1f} s compiling), "
                       f"{len(res.figures)} figures", file=sys.stderr)
    write_report(out, results, args.quick)
    print(f"reproduce: {len(results)} studies in {time.perf_counter() - t0:.1f} s; report: {out / 'report.md'}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="run the studies that reproduce the paper and write report.md",
                       description="Run every study (or those named by --only) with built-in defaults, writing "
                       "figures (PNG), data (CSV) and DIR/report.md, one page with every figure, the comparison "
                       "table and the paper's conclusions checked one by one.")
    p.add_argument("--out", metavar="DIR", default="results", help="output directory (default: results)")
    p.add_argument("--only", metavar="NAME[,NAME]", help="run only these studies")
    p.add_argument("--quick", action="store_true", help="reduced sizes: a smoke run (80-120 s on two cores "
                   "with a fresh compilation cache, 25-35 s once it is warm)")
    p.add_argument("--force", action="store_true", help="overwrite an earlier report in DIR")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_reproduce)
