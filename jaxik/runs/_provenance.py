"""How a run ran: ``meta.json`` (the sweep, the environment, compile time, memory, costs)."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path as FsPath

import jax

from jaxik.runs._folder import write_file
from jaxik.runs._sweep import Sweep


def write_meta(out: FsPath, sweep: Sweep, extra: dict) -> dict:
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta.update({
        "sweep": sweep.name, "sweep_file": sweep.path, "fingerprint": sweep.fingerprint(),
        "seed": sweep.seed, "dtype": sweep.dtype, "trajectories": sweep.trajectories,
        "settings": len(sweep.settings), "families": [f.name for f in sweep.families],
        "steps": sweep.steps, "dt": sweep.dt, "chunk_size": sweep.chunk_size, "hold": sweep.hold,
    })
    if not sweep.uniform:  # the groups' own trajectories (ids 0..n-1 of each family), one per setting
        meta["setting_trajectories"] = list(sweep.setting_counts())
    meta.update(extra)
    tmp = meta_path.with_suffix(".tmp")
    write_file(tmp, json.dumps(meta, indent=2, default=str))  # never through a link
    tmp.replace(meta_path)
    return meta


class _CompileClock:
    """Seconds JAX spent tracing, lowering and compiling (its ``/jax/core/compile/*``
    duration events), summed from the first :func:`compile_seconds` call on; one
    listener per process."""

    total = 0.0
    installed = False

    @classmethod
    def install(cls) -> None:
        if not cls.installed:
            def listen(event, duration, **_):
                if event.startswith("/jax/core/compile/"):
                    cls.total += duration

            jax.monitoring.register_event_duration_secs_listener(listen)
            cls.installed = True


def compile_seconds() -> float:
    """JAX compile time of this process so far (s), from the first call on."""
    _CompileClock.install()
    return _CompileClock.total


def peak_rss_mb() -> float:
    """This process's peak resident memory (MB; ``ru_maxrss`` is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def git_dirty() -> bool | None:
    """Does the package's checkout have uncommitted changes to tracked files (``None``: not a checkout)?"""
    try:
        res = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=FsPath(__file__).parent,
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(res.stdout.strip()) if res.returncode == 0 else None


def output_sizes(out: FsPath) -> dict:
    """Bytes of each output file (figures summed) of a finished run."""
    names = ("runs.parquet", "summary.csv", "summary.parquet", "report.md", "report.html", "recording.rrd")
    sizes = {n: (out / n).stat().st_size for n in names if (out / n).is_file()}
    figs = out / "figures"
    if figs.is_dir():
        sizes["figures"] = sum(p.stat().st_size for p in figs.iterdir() if p.is_file())
    return sizes


def environment() -> dict:
    def v(name):
        try:
            return version(name)
        except PackageNotFoundError:
            return None

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=FsPath(__file__).parent, capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "versions": {n: v(n) for n in ("jaxik", "jax", "jaxlib", "numpy", "pandas", "pyarrow", "rerun-sdk", "matplotlib")},
        "python": sys.version.split()[0], "platform": platform.platform(),
        "backend": jax.default_backend(), "devices": [str(d) for d in jax.local_devices()],
        "process_count": jax.process_count(), "git_commit": commit,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
