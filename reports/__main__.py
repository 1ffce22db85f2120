"""``python -m reports DIR``: write DIR/report.html and DIR/report.md from DIR/runs.parquet."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m reports",
        description="Build the robustness report of a sweep: DIR/runs.parquet (written by run_sweep.py) "
                    "becomes DIR/report.html (self-contained, figures embedded) and DIR/report.md "
                    "(figures in DIR/figures/).")
    parser.add_argument("dir", metavar="DIR", help="the sweep's output folder (or its runs.parquet)")
    paper = parser.add_mutually_exclusive_group()
    paper.add_argument("--paper", dest="paper", action="store_true", default=None,
                       help="re-simulate the seed's scenario (figs. 6 and 8) even if the sweep lacks the "
                            "'paper' family (default: when it has it or DIR holds a sweep's meta.json)")
    paper.add_argument("--no-paper", dest="paper", action="store_false",
                       help="never re-simulate the seed's scenario")
    parser.add_argument("--robust-level", type=float, default=0.9, metavar="P",
                        help="a setting is robust when the lower 95%% bound of its clean-completion "
                             "rate is at least P (default 0.9)")
    parser.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")
    args = parser.parse_args(argv)
    if not 0 <= args.robust_level <= 1:
        parser.error(f"--robust-level must lie in [0, 1], got {args.robust_level}")

    # A missing table is reported before JAX and matplotlib are imported (seconds).
    target = Path(args.dir)
    table = target if (target.suffix == ".parquet" and not target.is_dir()) else target / "runs.parquet"
    if not table.is_file():
        where = f"{table.parent}: no such directory" if not table.parent.is_dir() else \
            f"{table}: no runs table here (expected the runs.parquet written by run_sweep.py)"
        print(f"error: {where}", file=sys.stderr)
        return 2

    from jaxik.core._text import terminal_text

    from ._build import build_report
    from ._load import ReportError

    try:
        out = build_report(args.dir, simulate_paper=args.paper, robust_level=args.robust_level)
    except ReportError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk while writing: the file and why, in one line
        print(f"error: {exc.filename or args.dir}: cannot be written ({exc.strerror or exc}); the report is "
              "incomplete: free space and run it again", file=sys.stderr)
        return 2
    if not args.quiet:  # user text reaches the terminal inert (the findings are escaped Markdown already)
        print(out["findings_md"])
        for note in out["notes"]:
            print(f"note: {terminal_text(note)}")
        print(f"wrote {out['html']}\nwrote {out['md']} (+ {len(out['figures'])} figures in "
              f"{out['md'].parent / 'figures'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
