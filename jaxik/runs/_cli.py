"""What ``run_sweep.py`` needs besides argparse: option checks, the progress bar, XLA flags,
the compile cache and the terminal tables of a finished run."""

from __future__ import annotations

import argparse
import hashlib
import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path as FsPath

import jax
import jaxlib
from jax._src import xla_bridge
from tqdm import tqdm

from jaxik.core._compile import LEGACY_FUSION_JAXLIB
from jaxik.engine._metrics import LEVELS
from jaxik.runs._folder import PARTS, FolderError  # noqa: F401  (run_sweep.py catches it)
from jaxik.runs._distributed import check_process_args
from jaxik.runs._size import SizeWarning
from jaxik.core._text import terminal_text
from jaxik.runs._orchestrate import PartWarning, RunError, SweepResult, default_out, folder_sweep, preflight  # noqa: F401
from jaxik.stats._select import RELAY_AXES
from jaxik.stats._yardstick import sentence, yardstick
from jaxik.core._run_keys import OVERRIDE_KEYS, RUN_SPECS
from jaxik.runs._sweep import Sweep, load_sweep


def parser(default_sweep: str) -> argparse.ArgumentParser:
    """The options of ``run_sweep.py``."""
    p = argparse.ArgumentParser(prog="run_sweep.py", description="Run a parameter sweep of the seed's q7 generator "
                                "over randomized trajectories and write runs.parquet, summary.csv/.parquet, "
                                "recording.rrd, report.html/.md and meta.json.")
    a = p.add_argument
    a("sweep", nargs="?", help=f"sweep file (TOML); default: {FsPath(default_sweep).name} in sweeps/, or with "
      "--resume DIR the folder's own sweep.toml")
    a("--out", metavar="DIR", help="output folder (default: runs/<sweep-name>-<timestamp>/)")
    for key in OVERRIDE_KEYS:  # overrides of the run-level keys, checked by their declarations
        s = RUN_SPECS[key]
        kind = dict(choices=s.choices) if s.kind == "choice" else dict(type=int, metavar=key[0].upper())
        allowed = f"range {s.range.text()}" if s.range else f"one of {', '.join(s.choices)}"
        a(f"--{key}", **kind, help=f"{s.doc} (overrides the file's {key}; {allowed})")
    a("--force", action="store_true", help="replace an existing output folder (only one written by jaxik: "
      "a folder without jaxik's .jaxik-run marker is refused)")
    a("--resume", metavar="DIR", help="complete an interrupted run in DIR from its own sweep.toml (a sweep file "
      "given beside it must be the same sweep)")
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


def show_warning(message, category, filename, lineno, file=None, line=None, _default=warnings.showwarning):
    """jaxik's own warnings (a part recomputed on resume, a solver's grid far costlier than
    the rest of the run) as one line; others as Python shows them."""
    if issubclass(category, (PartWarning, SizeWarning)):
        print(f"run_sweep.py: warning: {message}", file=sys.stderr, flush=True)
    else:
        _default(message, category, filename, lineno, file, line)


# A day: longer than any cluster's start-up, and far inside the runtime's 32-bit
# millisecond timeouts (jaxik.runs._distributed.FOREVER_S).
MAX_CONNECT_TIMEOUT_S = 86400


def check_cli_args(args) -> None:
    """The options of ``run_sweep.py`` that need no sweep (``RunError``)."""
    if args.force and args.resume:
        raise RunError("--force and --resume exclude each other")
    if getattr(args, "max_rows", None) is not None and args.max_rows < 1:
        raise RunError(f"--max-rows {args.max_rows}: must be >= 1")
    if not 0 < args.connect_timeout <= MAX_CONNECT_TIMEOUT_S:
        raise RunError(f"--connect-timeout {args.connect_timeout}: must lie in (0, {MAX_CONNECT_TIMEOUT_S}] seconds")
    multi = check_process_args(args.coordinator, args.num_processes, args.process_id, args.distributed)
    if multi and not (args.resume or args.out):
        raise RunError("a multi-process run needs --out DIR (or --resume DIR): the same folder, on a file system "
                       "shared by every process")


def cli_sweep(args, default_sweep: str) -> Sweep:
    """The sweep the options name: the sweep file (default ``default_sweep``) with the
    override flags; ``--resume DIR`` without a sweep file: the folder's own sweep.toml."""
    overrides = {k: getattr(args, k) for k in OVERRIDE_KEYS}
    if args.resume and args.sweep is None:
        return folder_sweep(FsPath(args.resume), overrides)
    return load_sweep(args.sweep or default_sweep, overrides, override_prefix="--")


class _Bar:
    """A tqdm bar as a ``progress(done, total)`` callable."""

    def __init__(self, desc: str):
        self.bar = tqdm(unit="step", unit_scale=True, dynamic_ncols=True, desc=desc)

    def __call__(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def progress_bar(sweep: Sweep, group) -> _Bar:
    """The bar names the sweep (and the process), as the interrupt message's --resume names the folder."""
    tag = f" [process {group.process_id}/{group.num_processes}]" if group.num_processes > 1 else ""
    return _Bar(sweep.name + tag)


# XLA CPU's older fusion pipeline, for float32 sweeps. Measured on the 2-core CPU
# (2026-12-16, relay f32 run_batch 4096 x 3000, 2 host devices, four runs each): first
# call 5.2-6.2 against 6.6-7.1 s, peak memory 390-395 against 609-618 MB, warm 6.9-7.8
# against 7.0-7.5 M trajectory-steps/s, the same rows (the default sweep's 6000 x 122
# columns bit-identical; the suite passes under it). Not for float64 sweeps: there it
# computed the gradient resolver's former jax.jvp slope wrong (its slope is now written by
# hand, right under both, but its float64 rows under them are unchecked); the float64
# steps that list it take it as a per-kernel option (Method.legacy_fusion).
LEGACY_FUSION = "--xla_cpu_use_fusion_emitters=false"


# LEGACY_FUSION_JAXLIB (jaxik.core._compile): the jaxlib releases whose XLA knows
# LEGACY_FUSION (a test starts XLA with it): an unknown flag in XLA_FLAGS aborts the
# process, so jaxik adds it only there (it changes speed and memory, not the rows).


def fast_compile_flags(sweep: Sweep, flags: str) -> str:
    """``XLA_FLAGS`` for ``sweep``: ``flags`` plus XLA CPU's legacy fusion for a float32
    sweep, unless ``flags`` already names ``xla_cpu_use_fusion_emitters`` (the user's
    choice wins) or the installed jaxlib is not one known to take the flag."""
    if "xla_cpu_use_fusion_emitters" in flags or sweep.dtype != "float32":
        return flags
    if not jaxlib.__version__.startswith(LEGACY_FUSION_JAXLIB):
        return flags
    return f"{flags} {LEGACY_FUSION}".strip()


def check_xla_flags(flags: str, cache: str | None = None) -> None:
    """That XLA starts with the user's ``XLA_FLAGS`` (``RunError`` naming the variable and
    what XLA said): XLA aborts the whole process on a flag it does not know, with a native
    line that names no variable, so a non-empty value is tried once in a child process
    (``JAX_PLATFORMS=cpu``, ~2 s) before JAX starts here. A value that started is
    remembered per jaxlib version in the cache folder's ``xla_flags_ok`` (``cache``:
    ``JAXIK_CACHE``; ``"off"``: nothing remembered)."""
    if not flags.strip():
        return
    key = hashlib.sha256(f"{jaxlib.__version__}\0{flags}".encode()).hexdigest()[:32]
    memo = None if cache == "off" else FsPath(cache or FsPath.home() / ".cache" / "jaxik" / "xla").parent / "xla_flags_ok"
    try:
        if memo is not None and key in memo.read_text().split():
            return
    except OSError:
        pass
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    try:
        res = subprocess.run([sys.executable, "-c", "import jax; jax.devices()"], env=env, capture_output=True,
                             text=True, timeout=300)
    except (OSError, subprocess.SubprocessError) as e:
        raise RunError(f"XLA_FLAGS = {flags!r}: could not try XLA with it ({e})") from None
    if res.returncode != 0:
        lines = [x for x in res.stderr.splitlines() if x.strip()]
        said = next((x for x in reversed(lines) if "XLA_FLAGS" in x or "flag" in x.lower()), lines[-1] if lines else "")
        said = said.split("] ", 1)[-1].strip()  # the text of a native log line
        raise RunError(f"XLA_FLAGS = {flags!r}: XLA does not start with it ({said or f'exit code {res.returncode}'}); "
                       "fix or unset the environment variable XLA_FLAGS")
    if memo is not None:
        try:
            memo.parent.mkdir(parents=True, exist_ok=True)
            with open(memo, "a") as f:
                f.write(key + "\n")
        except OSError:
            pass


def use_fast_compile(sweep: Sweep) -> bool:
    """Set :func:`fast_compile_flags` in ``XLA_FLAGS`` before JAX starts its backends (the
    CLI's choice; meta.json records the flags). Returns whether it changed them."""
    flags = os.environ.get("XLA_FLAGS", "")
    new = fast_compile_flags(sweep, flags)
    if new == flags or xla_bridge.backends_are_initialized():
        return False
    os.environ["XLA_FLAGS"] = new
    return True


def use_compile_cache(cache: str | None) -> None:
    """JAX's persistent compile cache in ``cache`` (default ``~/.cache/jaxik/xla``; ``"off"``: none)."""
    cache = cache or str(FsPath.home() / ".cache" / "jaxik" / "xla")
    if cache != "off":
        jax.config.update("jax_compilation_cache_dir", cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _ci(r, name: str) -> str:
    """``52.2% [49.1, 55.3]`` from a summary row; the upper bound at k = 0 keeps its decimal.
    A level the row's method does not assess (a NaN rate, jaxik.stats.summarize) is "–"."""
    if math.isnan(getattr(r, name + "_rate")):
        return "–"
    return f"{getattr(r, name + '_rate'):6.1%} [{getattr(r, name + '_lo'):.1%}, {getattr(r, name + '_hi'):.1%}]"


def _table(head, cols) -> list[str]:
    widths = [max(len(h), *(len(c[i]) for c in cols)) for i, h in enumerate(head)]
    line = lambda row: "  ".join(v.ljust(w) for v, w in zip(row, widths)).rstrip()  # noqa: E731
    return [line(head), "  ".join("-" * w for w in widths), *map(line, cols)]



def plan_shape(sweep) -> str:
    """``"1000 trajectories x 6 settings"``; with groups' own counts, one term per count in
    sweep order: ``"(1000 trajectories x 6 settings + 256 x 2)"``."""
    by: dict[int, int] = {}
    for n in sweep.setting_counts():
        by[n] = by.get(n, 0) + 1
    terms = [f"{n} trajectories x {k} settings" if i == 0 else f"{n} x {k}" for i, (n, k) in enumerate(by.items())]
    return terms[0] if len(terms) == 1 else f"({' + '.join(terms)})"

def summary_text(result: SweepResult) -> str:
    """The terminal tables of a finished run, led by the yardstick when the sweep has an
    oracle (:func:`jaxik.stats._yardstick.sentence`, one line per family); then the
    success levels, strictest first, with
    their 95 % Wilson intervals over n; then joint reversals, peak joint speed against
    its limit and base switches) and the list of files and folders written. The fixed
    base reads no generator parameter: its relay axes (J_th, the base speed) print as "-"."""
    sweep, summary, stats = result.sweep, result.summary, result.stats
    lv = [k for k in reversed(LEVELS) if f"{k}_rate" in summary]
    rows1, rows2 = [], []
    for r in summary.itertuples():
        fixed = r.method == "fixed"
        label = terminal_text(getattr(r, "label", ""))  # user text: no escape sequence reaches the terminal
        ident = (terminal_text(r.family), str(r.setting), label, r.method,
                 *("-" if fixed else f"{getattr(r, c):g}" for c in RELAY_AXES), str(r.n))
        rows1.append((*ident, *(_ci(r, k) for k in lv), f"{r.jump_rate:6.1%}", f"{r.violation_rate:6.1%}"))
        g = lambda c, f="{:.3g}": f.format(getattr(r, c)) if hasattr(r, c) else "-"  # noqa: E731
        rows2.append((terminal_text(r.family), str(r.setting), label,
                      f"{g('reversal_rate_max_mean')} / {g('reversal_rate_max_p95')} / {g('reversal_rate_max_max')}",
                      f"{g('speed_ratio_p95')} / {g('speed_ratio_max')}",
                      "-" if fixed else f"{g('base_switch_rate_mean')} / {g('base_switch_rate_max')}",
                      "-" if fixed else f"{r.base_travel_median:.2f}"))
    head1 = ("family", "set", "label", "method", *RELAY_AXES, "n", *(f"{k} [95% CI]" for k in lv), "jump",
             "violation")
    head2 = ("family", "set", "label", "worst joint reversals/s mean / p95 / max", "peak speed/limit p95 / max",
             "base switches/s mean / max", "base travel (m, median)")
    # The yardstick leads (issue 18): what is achievable, and how much of it each method follows.
    lead = [ln for fam, y in yardstick(result.runs).items()
            for ln in textwrap.wrap(sentence(f"{terminal_text(fam)} paths", y), 110)]
    lines = ["", *lead, *([""] if lead else []), *_table(head1, rows1), "", *_table(head2, rows2)]
    nf = len(sweep.families)
    rate = f"; {stats['steps_per_s'] / 1e6:.2f} M trajectory-steps/s" if stats.get("steps_per_s") else ""
    folders = [result.out / d for d in ("figures", PARTS) if (result.out / d).is_dir()]
    lines += ["", f"{len(result.runs)} rows ({plan_shape(sweep)} x "
              f"{nf} famil{'y' if nf == 1 else 'ies'}), {sweep.steps} steps each, in {result.wall_s:.1f} s{rate}",
              f"written to {terminal_text(result.out)}/:", *(f"  {terminal_text(p)}" for p in result.files),
              *(f"  {terminal_text(p)}/ ({sum(1 for _ in p.iterdir())} files)" for p in folders)]
    return "\n".join(lines)
