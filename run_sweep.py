#!/usr/bin/env python
"""Parameter sweep CLI: run a sweep file through the jaxik batch engine.

    python run_sweep.py [SWEEP.toml] [--out DIR] [--trajectories N] [--seed S]
                        [--dtype float32|float64] [--force | --resume DIR]

With no sweep file it runs sweeps/default.toml. See README.md for the sweep format,
multi-process use (--coordinator/--num-processes/--process-id) and GPUs (--device).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DEFAULT_SWEEP = HERE / "sweeps" / "default.toml"
EXIT_USAGE = 2


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="run_sweep.py",
        description="Run a parameter sweep of the seed's q7 generator over randomized trajectories "
        "and write runs.parquet, summary.csv/.parquet, recording.rrd, report.html/.md and meta.json.",
    )
    p.add_argument("sweep", nargs="?", default=str(DEFAULT_SWEEP),
                   help="sweep file (TOML); default: sweeps/default.toml")
    p.add_argument("--out", metavar="DIR", help="output folder (default: runs/<sweep-name>-<timestamp>/)")
    p.add_argument("--trajectories", type=int, metavar="N", help="trajectories per setting and family (overrides the file)")
    p.add_argument("--seed", type=int, metavar="S", help="PRNG seed of the path families and random axes (overrides the file)")
    p.add_argument("--dtype", choices=("float32", "float64"), help="floating-point precision (overrides the file)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output folder")
    p.add_argument("--resume", metavar="DIR", help="complete an interrupted run in DIR (same sweep and options)")
    p.add_argument("--no-recording", action="store_true", help="skip recording.rrd")
    p.add_argument("--no-report", action="store_true", help="skip report.html/report.md")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    g = p.add_argument_group("devices and processes")
    g.add_argument("--device", choices=("cpu", "gpu"), help="JAX platform (default: JAX's choice; GPU if one is installed)")
    g.add_argument("--coordinator", metavar="HOST:PORT", help="jax.distributed coordinator address (process 0 listens there)")
    g.add_argument("--num-processes", type=int, metavar="N", help="number of processes in a multi-process run")
    g.add_argument("--process-id", type=int, metavar="I", help="this process's id in [0, N)")
    g.add_argument("--distributed", choices=("auto",),
                   help="'auto': let jax.distributed.initialize() detect the cluster (e.g. SLURM)")
    g.add_argument("--connect-timeout", type=int, default=60, metavar="S",
                   help="seconds to wait for the coordinator and the other processes (default 60)")
    return p


def fail(msg: str) -> int:
    print(f"run_sweep.py: error: {msg}", file=sys.stderr)
    return EXIT_USAGE


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    if args.force and args.resume:
        return fail("--force and --resume exclude each other")
    if args.trajectories is not None and args.trajectories < 1:
        return fail(f"--trajectories {args.trajectories}: must be >= 1")
    if args.seed is not None and args.seed < 0:
        return fail(f"--seed {args.seed}: must be >= 0")
    multi = any(v is not None for v in (args.coordinator, args.num_processes, args.process_id))
    if multi:
        if args.coordinator is None or args.num_processes is None or args.process_id is None:
            return fail("a multi-process run needs --coordinator, --num-processes and --process-id together")
        if args.num_processes < 1:
            return fail(f"--num-processes {args.num_processes}: must be >= 1")
        if not 0 <= args.process_id < args.num_processes:
            return fail(f"--process-id {args.process_id}: must lie in [0, {args.num_processes})")
        if ":" not in args.coordinator:
            return fail(f"--coordinator {args.coordinator!r}: must be HOST:PORT")
    if (multi or args.distributed) and not (args.out or args.resume):
        return fail("a multi-process run needs --out DIR (or --resume DIR): the same folder, on a file system "
                    "shared by every process")

    # Validate the sweep before JAX starts or anything is compiled.
    from jaxik._sweep import SweepError, load_sweep

    overrides = {"trajectories": args.trajectories, "seed": args.seed, "dtype": args.dtype}
    try:
        sweep = load_sweep(args.sweep, overrides)
    except SweepError as e:
        return fail(str(e))

    if args.resume:
        out = Path(args.resume)
    elif args.out:
        out = Path(args.out)
    else:
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        out = Path("runs") / f"{sweep.name}-{stamp}"

    import jax

    cache = os.environ.get("JAXIK_CACHE", str(Path.home() / ".cache" / "jaxik" / "xla"))
    if cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    from jaxik import _distributed as dist
    from jaxik._runner import RunError

    # The platform, the CPU device count and the multi-process runtime must all be set
    # before JAX starts its backends; start() does them in that order, then starts them.
    try:
        group = dist.start(args.coordinator, args.num_processes, args.process_id, args.distributed,
                           args.connect_timeout, device=args.device)
    except dist.DistributedError as e:
        return fail(str(e))
    try:
        return run(args, sweep, out, group)
    except (RunError, dist.DistributedError) as e:
        group.abort(str(e))
        return fail(str(e))
    except KeyboardInterrupt:
        group.abort("interrupted")
        print(f"\ninterrupted: finished chunks are kept in {out}/parts; complete the run with\n"
              f"  python run_sweep.py {args.sweep} --resume {out}", file=sys.stderr)
        return 130
    finally:
        group.close()


def run(args, sweep, out: Path, group) -> int:

    from jaxik import _runner as R

    t_start = time.perf_counter()
    all_tasks = R.tasks(sweep)

    def prepare():  # process 0 only, once every process has shown the same sweep
        R.prepare_folder(out, sweep, force=args.force, resume=bool(args.resume))
        return [i for i, t in enumerate(all_tasks) if not (out / R.PARTS / t.part_name(sweep)).is_file()]

    pending = group.agree(sweep.fingerprint(), prepare, out)
    todo = [all_tasks[i] for i in group.share(pending)]
    plan = R.sweep_plan(sweep)
    total = sum(len(plan.rows(t.chunk)) for t in todo) * sweep.steps
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True,
                   desc=f"{sweep.name}" + (f" [process {group.process_id}/{group.num_processes}]" if group.num_processes > 1 else ""))
    stats = R.compute(out, sweep, todo, progress=bar.update if bar else None)
    if bar:
        bar.close()
    group.done()
    if group.process_id != 0:
        print(f"process {group.process_id}: {stats['computed_chunks']} chunk(s) written to {out / R.PARTS}")
        return 0
    group.wait_all(timeout_s=None)

    R.merge(out, sweep)
    runs = R.load_runs(out)
    summary = R.summarize_runs(out, runs)
    paper = R.paper_scenario(sweep) if (not args.no_recording or not args.no_report) else None
    findings = None
    if not args.no_report:
        import reports

        rep = reports.build_report(out, paper_runs=(paper[0][1], paper[0][2]) if paper else None)
        findings = rep.get("findings_md") if isinstance(rep, dict) else None
    if not args.no_recording:
        R.record(out, sweep, runs, summary, findings, paper_runs=paper)
    wall = time.perf_counter() - t_start
    R.write_meta(out, sweep, {**R.environment(), "wall_s": wall, **stats,
                              "rows": len(runs), "completed_at": _now()})
    print_table(summary)
    print(f"\n{len(runs)} rows ({sweep.trajectories} trajectories x {len(sweep.settings)} settings x "
          f"{len(sweep.families)} famil{'y' if len(sweep.families) == 1 else 'ies'}), {sweep.steps} steps each, "
          f"in {wall:.1f} s" + (f"; {stats['steps_per_s'] / 1e6:.2f} M trajectory-steps/s" if stats.get("steps_per_s") else ""))
    print(f"written to {out}/:")
    for name in ("runs.parquet", "summary.csv", "summary.parquet", "recording.rrd", "report.html", "report.md",
                 "sweep.toml", "meta.json"):
        if (out / name).exists():
            print(f"  {out / name}")
    return 0


def _now() -> str:
    return _dt.datetime.now().isoformat(timespec="seconds")


def print_table(summary) -> None:
    cols = []
    for r in summary.itertuples():
        cols.append((
            r.family, str(r.setting), str(getattr(r, "label", "")), r.method,
            f"{r.J_th:g}", f"{r.q7_dot:g}",
            f"{r.clean_rate:6.1%} [{r.clean_lo:.1%}, {r.clean_hi:.1%}]",
            f"{r.jump_rate:6.1%}", f"{r.violation_rate:6.1%}", f"{r.base_travel_median:.2f}",
        ))
    head = ("family", "set", "label", "method", "J_th", "q7_dot", "clean completion [95% CI]", "jump", "violation", "base travel (m, median)")
    widths = [max(len(h), *(len(c[i]) for c in cols)) for i, h in enumerate(head)]
    line = lambda row: "  ".join(v.ljust(w) for v, w in zip(row, widths))  # noqa: E731
    print("\n" + line(head))
    print("  ".join("-" * w for w in widths))
    for c in cols:
        print(line(c))


if __name__ == "__main__":
    sys.exit(main())
