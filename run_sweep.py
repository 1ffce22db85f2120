#!/usr/bin/env python
"""Parameter sweep CLI: parses arguments, composes the outputs (the report, then the
recording), prints, and maps errors to exit codes; the work is :func:`jaxik.run_sweep`.
See docs/cli.md for every option, several processes and GPUs."""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

DEFAULT_SWEEP = Path(__file__).resolve().parent / "sweeps" / "default.toml"


def fail(msg) -> int:
    print(f"run_sweep.py: error: {msg}", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["inspect"]:  # python run_sweep.py inspect DIR --trajectory I --setting S
        from jaxik.inspect import main as inspect_main

        return inspect_main(argv[1:], prog="run_sweep.py inspect", name="run_sweep.py")
    from jaxik.runs import _cli as C

    args = C.parser(str(DEFAULT_SWEEP)).parse_args(argv)
    import jaxik
    import reports
    from jaxik.runs import _distributed as dist

    # User errors: one line naming the file, key or flag and the value, exit 2. Any other
    # exception is a bug and keeps its traceback.
    user_errors = (jaxik.RunError, jaxik.SweepError, dist.DistributedError, ValueError)
    shown, warnings.showwarning = warnings.showwarning, C.show_warning  # jaxik's warnings: one line each
    try:  # everything is checked before JAX starts or anything is compiled
        C.check_cli_args(args)
        sweep = C.cli_sweep(args, str(DEFAULT_SWEEP))
        out = Path(args.resume or args.out) if (args.resume or args.out) else C.default_out(sweep)
        if not (args.distributed or args.coordinator):  # several processes: process 0 checks after the handshake
            out = C.preflight(sweep, out, resume=bool(args.resume), force=args.force, max_rows=args.max_rows)
        C.check_xla_flags(os.environ.get("XLA_FLAGS", ""), os.environ.get("JAXIK_CACHE"))
    except user_errors as e:
        warnings.showwarning = shown
        return fail(e)
    C.use_compile_cache(os.environ.get("JAXIK_CACHE"))
    C.use_fast_compile(sweep)
    try:  # platform, CPU devices and the multi-process runtime, then JAX's backends
        group = dist.start(args.coordinator, args.num_processes, args.process_id, args.distributed,
                           args.connect_timeout, device=args.device)
    except dist.DistributedError as e:
        warnings.showwarning = shown
        return fail(e)
    bar = None if args.quiet else C.progress_bar(sweep, group)

    def stage(text):  # no silence after the bar reaches 100 %: say which output is being written
        if bar is not None:
            bar.close()
            print(f"writing {text} ...", file=sys.stderr, flush=True)

    skip = {"report": args.no_report, "recording": args.no_recording}
    outputs = [o for o in reports.OUTPUTS if not skip[o.name]]
    try:
        res = jaxik.run_sweep(sweep, out, resume=bool(args.resume), force=args.force, outputs=outputs,
                              progress=bar, group=group, max_rows=args.max_rows, stage=stage)
    except (*user_errors[:3], C.FolderError) as e:
        return fail(e)
    except KeyboardInterrupt:
        print(f"\ninterrupted: finished chunks are kept in {out}/parts; complete the run with\n"
              f"  python run_sweep.py --resume {out}", file=sys.stderr)
        return 130
    finally:
        warnings.showwarning = shown
        if bar:
            bar.close()
        group.close()
    if res.process_id != 0:
        print(f"process {res.process_id}: {res.stats['computed_chunks']} chunk(s) written to {out / 'parts'}")
    else:
        print(C.summary_text(res))
    return 0


if __name__ == "__main__":
    code = main()
    # Every output file is written and closed, the recording's sink disconnected and the
    # processes' group closed by now: skip the interpreter's teardown of JAX and XLA
    # (~0.5 s measured at the end of the main job) and exit with the code.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
