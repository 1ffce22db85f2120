#!/usr/bin/env python
"""Parameter sweep CLI: parses arguments, prints, and maps errors to exit codes; the work
is :func:`jaxik.run_sweep`. See README.md for the sweep format, multi-process use
(--coordinator/--num-processes/--process-id) and GPUs (--device).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path

DEFAULT_SWEEP = Path(__file__).resolve().parent / "sweeps" / "default.toml"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="run_sweep.py", description="Run a parameter sweep of the seed's q7 generator "
                                "over randomized trajectories and write runs.parquet, summary.csv/.parquet, "
                                "recording.rrd, report.html/.md and meta.json.")
    a = p.add_argument
    a("sweep", nargs="?", default=str(DEFAULT_SWEEP), help="sweep file (TOML); default: sweeps/default.toml")
    a("--out", metavar="DIR", help="output folder (default: runs/<sweep-name>-<timestamp>/)")
    a("--trajectories", type=int, metavar="N", help="trajectories per setting and family (overrides the file)")
    a("--seed", type=int, metavar="S", help="PRNG seed of the path families and random axes (overrides the file)")
    a("--dtype", choices=("float32", "float64"), help="floating-point precision (overrides the file)")
    a("--force", action="store_true", help="replace an existing output folder (only one written by jaxik: "
      "a folder without jaxik's .jaxik-run marker is refused)")
    a("--resume", metavar="DIR", help="complete an interrupted run in DIR (same sweep and options)")
    a("--max-rows", type=int, metavar="N", help="refuse a sweep of more than N (family, setting, trajectory) rows "
      "(default: the limit follows from the machine's available memory)")
    a("--no-recording", action="store_true", help="skip recording.rrd")
    a("--no-report", action="store_true", help="skip report.html/report.md")
    a("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("devices and processes").add_argument
    g("--device", choices=("cpu", "gpu"), help="JAX platform (default: JAX's choice; GPU if one is installed)")
    g("--coordinator", metavar="HOST:PORT", help="jax.distributed coordinator address (process 0 listens there)")
    g("--num-processes", type=int, metavar="N", help="number of processes in a multi-process run")
    g("--process-id", type=int, metavar="I", help="this process's id in [0, N)")
    g("--distributed", choices=("auto",), help="'auto': let jax.distributed.initialize() detect the cluster (e.g. SLURM)")
    g("--connect-timeout", type=int, default=60, metavar="S",
      help="seconds to wait for the coordinator and the other processes, in (0, 86400] (default 60)")
    return p


def fail(msg) -> int:
    print(f"run_sweep.py: error: {msg}", file=sys.stderr)
    return 2


def _show_warning(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """jaxik's own warnings (a part recomputed on resume) as one line; others as Python shows them."""
    from jaxik._runner import PartWarning

    if issubclass(category, PartWarning):
        print(f"run_sweep.py: warning: {message}", file=sys.stderr, flush=True)
    else:
        _default(message, category, filename, lineno, file, line)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["inspect"]:  # python run_sweep.py inspect DIR --trajectory I --setting S
        from jaxik.inspect import main as inspect_main

        return inspect_main(argv[1:])
    args = parser().parse_args(argv)
    import jaxik
    from jaxik import _distributed as dist
    from jaxik import _runner as R

    # User errors: one line naming the file, key or flag and the value, exit 2. Any other
    # exception is a bug and keeps its traceback.
    user_errors = (R.RunError, jaxik.SweepError, dist.DistributedError, ValueError)
    try:  # everything is checked before JAX starts or anything is compiled
        R.check_cli_args(args)
        sweep = jaxik.load_sweep(args.sweep, {"trajectories": args.trajectories, "seed": args.seed, "dtype": args.dtype})
        out = Path(args.resume or args.out) if (args.resume or args.out) else R.default_out(sweep)
        if not (args.distributed or args.coordinator):  # several processes: process 0 checks after the handshake
            out = R.preflight(sweep, out, resume=bool(args.resume), force=args.force, max_rows=args.max_rows)
    except user_errors as e:
        return fail(e)
    R.use_compile_cache(os.environ.get("JAXIK_CACHE"))
    R.use_fast_compile(sweep)
    try:  # platform, CPU devices and the multi-process runtime, then JAX's backends
        group = dist.start(args.coordinator, args.num_processes, args.process_id, args.distributed,
                           args.connect_timeout, device=args.device)
    except dist.DistributedError as e:
        return fail(e)
    bar = None if args.quiet else R.progress_bar(sweep, group)

    def stage(text):  # no silence after the bar reaches 100 %: say which output is being written
        if bar is not None:
            bar.close()
            print(f"writing {text} ...", file=sys.stderr, flush=True)

    shown, warnings.showwarning = warnings.showwarning, _show_warning
    try:
        res = jaxik.run_sweep(sweep, out, resume=bool(args.resume), force=args.force, recording=not args.no_recording,
                              report=not args.no_report, progress=bar, group=group, max_rows=args.max_rows,
                              stage=stage)
    except (R.RunError, jaxik.SweepError, dist.DistributedError, R.FolderError) as e:
        return fail(e)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished chunks are kept in {out}/parts; complete the run with\n"
              f"  python run_sweep.py {args.sweep} --resume {out}", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = shown
        if bar:
            bar.close()
        group.close()
    if res.process_id != 0:
        print(f"process {res.process_id}: {res.stats['computed_chunks']} chunk(s) written to {out / R.PARTS}")
    else:
        print(R.summary_text(res))
    return 0


if __name__ == "__main__":
    code = main()
    # Every output file is written and closed, the recording's sink disconnected and the
    # processes' group closed by now: skip the interpreter's teardown of JAX and XLA
    # (~0.5 s measured at the end of the main job) and exit with the code.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
