"""Scaling of the batch engine: batch size, devices, processes, and memory of big sweeps.

    python benchmarks/bench_scaling.py            # batch 1e2..1e6, devices 1-2, processes 1-2, memory 1e4..1e6
    python benchmarks/bench_scaling.py --quick    # smoke run (~1-2 min on 2 cores)
    python benchmarks/bench_scaling.py --only batch,memory --max-batch 100000

Four measurements, each configuration in its own subprocess (its own device count,
compile cache hits, peak memory):

- ``batch``: trajectory-steps/s of :func:`jaxik.run_batch` against the number of
  trajectories (one chunk up to ``--chunk``, then several), on all host devices. Every
  chunk shape is compiled and run once before the timed run.
- ``devices``: the same at a fixed batch on 1 and 2 host CPU devices
  (``JAX_NUM_CPU_DEVICES``).
- ``processes``: ``run_sweep.py`` as 1 process (1 and 2 devices) and as 2 processes of
  1 device on localhost (``--coordinator``). The steady rate is read off the part
  files' write times, over the window where every process is computing, so compilation
  is left out; the end-to-end wall time, which includes it, is recorded too (a process
  other than 0 never hits the persistent compile cache: JAX writes it from process 0
  only, so that process starts computing one compilation late).
- ``memory``: peak resident memory of ``run_sweep.py`` against the number of
  trajectories (the kernel loaded from the compile cache), sampled from ``/proc`` every
  10 ms while chunks are computed and written (``compute``), and the process's own peak
  over the whole run (``total``: with the merge into ``runs.parquet`` and the summary).

Results: ``benchmarks/results/bench_scaling.json`` and ``bench_scaling.png``. Short runs
are best of up to 5 repeats. The load average and the CPU seconds of every run are
recorded: on a busy machine wall-clock rates are pessimistic and say little about
parallel speed-up (``cores busy`` = CPU s / wall s shows how much of the machine a run got).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
CLI = ROOT / "run_sweep.py"

SWEEP = """\
name = "bench"
seed = 0
trajectories = {n}
dt = 0.01
steps = {steps}
dtype = "float32"
chunk_size = {chunk}
[family]
name = "seed_like"
[settings]
method = "relay"
"""


# ====================================================================== worker side
def worker_batch(cfg) -> list[dict]:
    """Timed run_batch at each size (after an untimed run of the same chunk shape)."""
    import jax

    import jaxik

    out = []
    warm = set()
    for n in cfg["sizes"]:
        chunk = min(n, cfg["chunk"])
        kw = dict(seed=0, steps=cfg["steps"], dt=0.01, chunk_size=chunk, dtype="float32")
        if chunk not in warm:
            t = time.perf_counter()
            jaxik.run_batch("seed_like", chunk, None, **kw)
            warm.add(chunk)
            first = time.perf_counter() - t
        else:
            first = None
        # Best of a few repeats where a run is short (other processes' load only slows runs down).
        best, spent, repeats = None, 0.0, 0
        while repeats < cfg.get("repeats", 5) and (repeats == 0 or spent < cfg.get("min_time_s", 3.0)):
            c0 = time.process_time()
            t = time.perf_counter()
            df = jaxik.run_batch("seed_like", n, None, **kw)
            wall = time.perf_counter() - t
            cpu = time.process_time() - c0
            assert len(df) == n
            spent += wall
            repeats += 1
            if best is None or wall < best[0]:
                best = (wall, cpu)
        wall, cpu = best
        out.append({"trajectories": n, "steps": cfg["steps"], "chunk_size": chunk, "devices": jax.local_device_count(),
                    "wall_s": wall, "cpu_s": cpu, "repeats": repeats, "steps_per_s": n * cfg["steps"] / wall,
                    "steps_per_cpu_s": n * cfg["steps"] / cpu, "first_run_s": first,
                    "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})
    return out


def worker(kind: str, cfg: dict) -> None:
    sys.path.insert(0, str(ROOT))
    res = {"batch": worker_batch}[kind](cfg)
    print("RESULT " + json.dumps(res), flush=True)


# ====================================================================== driver side
def _env(cache: Path, devices: int | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    env["JAXIK_CACHE"] = str(cache)
    env["PYTHONUNBUFFERED"] = "1"
    if devices:
        env["JAX_NUM_CPU_DEVICES"] = str(devices)
    else:
        env.pop("JAX_NUM_CPU_DEVICES", None)
    return env


def run_worker(kind: str, cfg: dict, env: dict, timeout: float = 3600) -> list[dict]:
    cmd = [sys.executable, __file__, "--worker", kind, "--cfg", json.dumps(cfg)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    if r.returncode != 0 or not lines:
        raise RuntimeError(f"worker {kind} {cfg} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT "):])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_kb(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_cli(sweep: Path, out: Path, env: dict, n_proc: int = 1, sample_memory: bool = False, n_chunks: int = 0):
    """Run a sweep with ``n_proc`` processes; returns wall time, per-process peak RSS and
    (if asked) the RSS samples of process 0 tagged by phase."""
    port = _free_port()
    procs = []
    t0 = time.perf_counter()
    for i in range(n_proc):
        cmd = [sys.executable, str(CLI), str(sweep), "--out", str(out), "--no-recording", "--no-report", "--quiet"]
        if n_proc > 1:
            cmd += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n_proc), "--process-id", str(i)]
        procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
    peak = {"compute": 0, "total": 0}
    parts = out / "parts"
    reaped = {}
    while sample_memory:
        pid, status, usage = os.wait4(procs[0].pid, os.WNOHANG)
        if pid:
            reaped[pid] = (status, usage)
            break
        rss = _rss_kb(procs[0].pid)
        n_parts = len(list(parts.glob("*.parquet"))) if parts.is_dir() else 0
        if n_parts < n_chunks:  # still computing; then merging and summarising
            peak["compute"] = max(peak["compute"], rss)
        peak["total"] = max(peak["total"], rss)
        time.sleep(0.01)
    results = []
    for p in procs:
        # wait4, not Popen.wait: it also gives the child's own peak RSS.
        status, usage = reaped.get(p.pid) or os.wait4(p.pid, 0)[1:]
        p.returncode = os.waitstatus_to_exitcode(status)
        err = p.stderr.read()
        if p.returncode != 0:
            raise RuntimeError(f"run_sweep.py failed ({p.returncode}): {err[-3000:]}")
        results.append({"ru_maxrss_mb": usage.ru_maxrss / 1024, "cpu_s": usage.ru_utime + usage.ru_stime})
    wall = time.perf_counter() - t0
    return wall, results, {k: v / 1024 for k, v in peak.items()}


def steady_rate(out: Path, n_proc: int, rows_per_chunk: int, steps: int) -> dict:
    """Trajectory-steps/s read off the part files' write times, compilation left out.

    Process ``p`` wrote tasks ``p, p + N, ...`` (a fresh run's pending list is every task
    in order). The rate counts the chunks finished inside the window where every process
    was computing (each past its first chunk, none finished): processes that start late
    (a process other than 0 compiles afresh) must not be counted as if they overlapped.
    """
    parts = sorted((out / "parts").glob("*.parquet"))
    times = [[f.stat().st_mtime for i, f in enumerate(parts) if i % n_proc == p] for p in range(n_proc)]
    if any(len(t) < 2 for t in times):
        raise RuntimeError("need at least 2 chunks per process for a steady rate")
    w0 = max(min(t) for t in times)
    w1 = min(max(t) for t in times)
    inside = sum(1 for t in times for x in t if w0 < x <= w1)
    rate = inside * rows_per_chunk * steps / (w1 - w0) if w1 > w0 and inside else None
    span = max(max(t) for t in times) - min(min(t) for t in times)
    return {"steady_steps_per_s": rate, "overlap_s": max(w1 - w0, 0.0), "chunks_in_overlap": inside,
            "compute_span_s": span, "late_start_s": w0 - min(min(t) for t in times)}


def bench_batch(args, cache) -> list[dict]:
    sizes = [n for n in (100, 1000, 10_000, 100_000, 1_000_000) if n <= args.max_batch]
    res = run_worker("batch", {"sizes": sizes, "steps": args.batch_steps, "chunk": args.chunk}, _env(cache, None))
    for r in res:
        print(f"  batch {r['trajectories']:>8}  {r['steps_per_s'] / 1e6:6.3f} M steps/s  "
              f"({r['wall_s']:.2f} s, {r['devices']} devices, chunk {r['chunk_size']})", flush=True)
    return res


def bench_devices(args, cache) -> list[dict]:
    out = []
    for d in (1, 2):
        r = run_worker("batch", {"sizes": [args.fixed_batch], "steps": args.fixed_steps, "chunk": args.chunk},
                       _env(cache, d))[0]
        print(f"  devices {d}  {r['steps_per_s'] / 1e6:6.3f} M steps/s  ({r['wall_s']:.2f} s; "
              f"{r['cpu_s'] / r['wall_s']:.2f} cores busy, {r['steps_per_cpu_s'] / 1e6:.3f} M steps per CPU s)", flush=True)
        out.append(r)
    return out


def bench_processes(args, cache, tmp: Path) -> list[dict]:
    n, chunk, steps = args.proc_trajectories, args.proc_chunk, args.proc_steps
    sweep = tmp / "procs.toml"
    sweep.write_text(SWEEP.format(n=n, steps=steps, chunk=chunk))
    warm = tmp / "procs-warm.toml"  # the same compiled shape, 2 chunks
    warm.write_text(SWEEP.format(n=2 * chunk, steps=steps, chunk=chunk))
    out = []
    for n_proc, devices in ((1, 1), (1, 2), (2, 1)):
        folder = tmp / f"procs-{n_proc}x{devices}"
        # Untimed first, so that process 0 (or the single process) loads its kernel from the cache.
        run_cli(warm, tmp / f"warm-{n_proc}x{devices}", _env(cache, devices), n_proc)
        wall, procs, _ = run_cli(sweep, folder, _env(cache, devices), n_proc)
        steady = steady_rate(folder, n_proc, chunk, steps)
        cpu = sum(p["cpu_s"] for p in procs)
        r = {"processes": n_proc, "devices_per_process": devices, "trajectories": n, "steps": steps,
             "chunk_size": chunk, **steady, "wall_s": wall, "end_to_end_steps_per_s": n * steps / wall,
             "cpu_s": cpu, "steps_per_cpu_s": n * steps / cpu, "per_process": procs}
        rate = steady["steady_steps_per_s"]
        print(f"  processes {n_proc} x {devices} device(s)  steady "
              + (f"{rate / 1e6:6.3f} M steps/s" if rate else "  n/a (no overlap)")
              + f" over {steady['overlap_s']:.1f} s, end to end {wall:.1f} s ({n * steps / wall / 1e6:.3f} M steps/s), "
              f"{cpu:.1f} CPU s, {n * steps / cpu / 1e6:.3f} M steps per CPU s", flush=True)
        out.append(r)
    return out


def bench_memory(args, cache, tmp: Path) -> list[dict]:
    out = []
    # Compile once, untimed, so that every measured run loads the kernel from the cache
    # (XLA's compiler would otherwise set the first run's peak).
    warm = tmp / "mem-warm.toml"
    warm.write_text(SWEEP.format(n=args.chunk, steps=args.memory_steps, chunk=args.chunk))
    run_cli(warm, tmp / "mem-warm", _env(cache, None), 1)
    for n in [m for m in (10_000, 100_000, 1_000_000) if m <= args.max_memory]:
        sweep = tmp / f"mem-{n}.toml"
        sweep.write_text(SWEEP.format(n=n, steps=args.memory_steps, chunk=args.chunk))
        n_chunks = -(-n // args.chunk)
        wall, rss, peak = run_cli(sweep, tmp / f"mem-{n}", _env(cache, None), 1, sample_memory=True,
                                  n_chunks=n_chunks)
        size = (tmp / f"mem-{n}" / "runs.parquet").stat().st_size / 2**20
        total = rss[0]["ru_maxrss_mb"]
        r = {"trajectories": n, "steps": args.memory_steps, "chunk_size": args.chunk, "chunks": n_chunks,
             "wall_s": wall, "peak_rss_compute_mb": peak["compute"], "peak_rss_total_mb": total,
             "runs_parquet_mb": size}
        print(f"  memory {n:>8} trajectories: peak RSS {peak['compute']:7.0f} MB computing, {total:7.0f} MB "
              f"over the run (runs.parquet {size:.0f} MB, {wall:.0f} s)", flush=True)
        out.append(r)
    return out


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 8))
    if res.get("batch"):
        b = res["batch"]
        ax[0, 0].plot([r["trajectories"] for r in b], [r["steps_per_s"] / 1e6 for r in b], "o-")
        ax[0, 0].set_xscale("log")
        ax[0, 0].set_xlabel("trajectories in the batch")
        ax[0, 0].set_ylabel("M trajectory-steps / s")
        ax[0, 0].set_title(f"batch size ({b[0]['devices']} CPU devices, {b[0]['steps']} steps)")
    if res.get("devices"):
        d = res["devices"]
        ax[0, 1].bar([str(r["devices"]) for r in d], [r["steps_per_s"] / 1e6 for r in d])
        ax[0, 1].set_xlabel("host CPU devices (one process)")
        ax[0, 1].set_ylabel("M trajectory-steps / s")
        ax[0, 1].set_title(f"devices (batch {d[0]['trajectories']}, {d[0]['steps']} steps)")
    if res.get("processes"):
        p = res["processes"]
        labels = [f"{r['processes']} proc x {r['devices_per_process']} dev" for r in p]
        x = range(len(p))
        ax[1, 0].bar([i - 0.2 for i in x], [(r["steady_steps_per_s"] or 0) / 1e6 for r in p], 0.4,
                     label="steady (all processes computing)")
        ax[1, 0].bar([i + 0.2 for i in x], [r["end_to_end_steps_per_s"] / 1e6 for r in p], 0.4, label="end to end")
        ax[1, 0].set_xticks(list(x), labels)
        ax[1, 0].set_ylabel("M trajectory-steps / s")
        ax[1, 0].set_title(f"processes on localhost (run_sweep.py, {p[0]['trajectories']} trajectories)")
        top = max(max((r["steady_steps_per_s"] or 0), r["end_to_end_steps_per_s"]) for r in p) / 1e6
        ax[1, 0].set_ylim(0, 1.4 * top)  # room for the legend
        ax[1, 0].legend(fontsize=8)
    if res.get("memory"):
        m = res["memory"]
        n = [r["trajectories"] for r in m]
        ax[1, 1].plot(n, [r["peak_rss_compute_mb"] for r in m], "o-", label="computing chunks")
        ax[1, 1].plot(n, [r["peak_rss_total_mb"] for r in m], "s--", label="whole run (with merge, summary)")
        ax[1, 1].set_xscale("log")
        ax[1, 1].set_xlabel("trajectories")
        ax[1, 1].set_ylabel("peak RSS (MB)")
        ax[1, 1].set_ylim(bottom=0)
        ax[1, 1].set_title(f"memory (run_sweep.py, {m[0]['steps']} steps, chunk {m[0]['chunk_size']})")
        ax[1, 1].legend()
    fig.suptitle(f"jaxik scaling on {res['machine']['cpu']} ({res['machine']['cores']} cores, "
                 f"load {res['machine']['load_avg'][0]:.1f} at start)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small sizes: a smoke run")
    p.add_argument("--only", default="batch,devices,processes,memory", help="comma-separated subset")
    p.add_argument("--max-batch", type=int, help="largest batch of the batch-size curve (default 1e6; quick 1e4)")
    p.add_argument("--batch-steps", type=int, help="steps of the batch-size curve (default 20)")
    p.add_argument("--chunk", type=int, default=4096, help="chunk size (rows a device pass)")
    p.add_argument("--fixed-batch", type=int, help="batch of the devices run (default 16384; quick 2048)")
    p.add_argument("--fixed-steps", type=int, help="steps of the devices run (default 200; quick 50)")
    p.add_argument("--proc-trajectories", type=int, help="trajectories of the processes run (default 65536; quick 4096)")
    p.add_argument("--proc-chunk", type=int, help="chunk of the processes run (default 2048; quick 256)")
    p.add_argument("--proc-steps", type=int, help="steps of the processes run (default 300; quick 100)")
    p.add_argument("--max-memory", type=int, help="largest sweep of the memory run (default 1e6; quick 1e5)")
    p.add_argument("--memory-steps", type=int, help="steps of the memory run (default 10; quick 5)")
    p.add_argument("--out", default=str(HERE / "results"), help="folder of bench_scaling.json/.png")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--cfg", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(args.worker, json.loads(args.cfg))
        return 0
    q = args.quick
    defaults = dict(max_batch=10_000 if q else 1_000_000, batch_steps=20, fixed_batch=2048 if q else 16384,
                    fixed_steps=50 if q else 200, proc_trajectories=4096 if q else 65536, proc_chunk=256 if q else 2048,
                    proc_steps=100 if q else 300,
                    max_memory=100_000 if q else 1_000_000, memory_steps=5 if q else 10)
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    only = set(args.only.split(","))
    unknown = only - {"batch", "devices", "processes", "memory"}
    if unknown:
        p.error(f"--only: unknown {sorted(unknown)}")

    res = {"machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                       "load_avg": os.getloadavg(), "python": platform.python_version(),
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S")},
           "args": vars(args)}
    with tempfile.TemporaryDirectory(prefix="jaxik-bench-") as tmp:
        tmp = Path(tmp)
        cache = tmp / "xla-cache"
        if "batch" in only:
            print("steps/s against batch size", flush=True)
            res["batch"] = bench_batch(args, cache)
        if "devices" in only:
            print("steps/s against host devices", flush=True)
            res["devices"] = bench_devices(args, cache)
        if "processes" in only:
            print("steps/s against processes (run_sweep.py on localhost)", flush=True)
            res["processes"] = bench_processes(args, cache, tmp)
        if "memory" in only:
            print("peak memory against sweep size (run_sweep.py)", flush=True)
            res["memory"] = bench_memory(args, cache, tmp)
    res["machine"]["load_avg_end"] = os.getloadavg()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_scaling.json").write_text(json.dumps(res, indent=2))
    plot(res, out / "bench_scaling.png")
    print(f"written: {out / 'bench_scaling.json'}, {out / 'bench_scaling.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
