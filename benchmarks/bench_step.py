"""Throughput of the per-step pipeline: trajectory-steps per second, compile time, memory.

One step of one (trajectory, setting) row = 3 IK solutions + indicators + the relay
decision + the metric/drive update (with one FK) + evaluating the path at s = min(v t, L).
Every configuration runs in its own subprocess, so its compile time and peak resident
memory (``ru_maxrss``) are its own, and the host device count can differ per run.

    python benchmarks/bench_step.py                  # main table (B=4096, T=3000)
    python benchmarks/bench_step.py --layouts        # + layout / unroll / sharding / math variants
    python benchmarks/bench_step.py --profile        # + kernel time by stage, top fused kernels
    python benchmarks/bench_step.py --baseline ../main   # every row also with another checkout's jaxik
    python benchmarks/bench_step.py --device gpu     # on the GPUs, 10^4..10^6 rows per device
    python benchmarks/bench_step.py --quick          # smoke run, small sizes
    python benchmarks/bench_step.py --batch 1024 --steps 500 --numpy-steps 50

Results: a table on stdout and ``benchmarks/results/bench_step.json``. Throughput is
measured on wall-clock time (best of the repeats); ``cpu_s`` is the process CPU time of
that run, which shows how much of the machine the run got (the load average at the start
is recorded too: numbers from a busy machine are pessimistic).

This file is the driver; each configuration runs as ``bench_step.py --worker CFG``, whose
code is ``_step_worker.py`` (the kinds of run) over ``_step_kernels.py`` (setup, patches,
the engine's structure written out).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from _step_worker import worker_main

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


# ====================================================================== driver side
def run_config(cfg, timeout):
    env = dict(os.environ)
    # cfg["root"]: the source tree whose jaxik this row measures (--baseline); this
    # checkout's by default. The worker code itself is always this checkout's (_step_worker.py).
    root = cfg.get("root", str(ROOT))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    try:
        proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(cfg)], capture_output=True,
                              text=True, timeout=timeout, env=env, cwd=root)
    except subprocess.TimeoutExpired:
        return dict(cfg, error=f"timeout after {timeout} s")
    res = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not res:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
        return dict(cfg, error=" | ".join(tail) or f"exit {proc.returncode}")
    out = dict(cfg, **json.loads(res[-1][7:]))
    out["process_s"] = time.perf_counter() - t0
    if out.get("steps_per_s") and out.get("cpu_s"):
        # Work per step independent of how much of the (shared) machine the run got.
        out["cpu_us_per_step"] = out["cpu_s"] / (out["B"] * out["T"]) * 1e6
    return out


def plan(args):
    B, T, Tn, Tl = args.batch, args.steps, args.numpy_steps, args.layout_steps
    f32 = dict(dtype="float32", B=B, T=T)
    main = [
        dict(name="run_batch f32, 2 host devices", kind="run_batch", devices=2, **f32),
        dict(name="engine f32", kind="engine", **f32),
        dict(name="engine f64", kind="engine", dtype="float64", B=B, T=T),
        dict(name="numpy reference f64", kind="numpy", dtype="float64", B=B, T=Tn),
        dict(name=f"memory: engine f32 B={args.mem_batch} T={T}", kind="engine", dtype="float32", B=args.mem_batch, T=T, reps=1),
        dict(name=f"memory: engine f32 B={args.mem_batch} T={10 * T}", kind="engine", dtype="float32", B=args.mem_batch, T=10 * T, reps=1),
        dict(name="IK f32 (fast math), 2 host devices", kind="ik", dtype="float32", N=args.ik_poses, devices=2),
        dict(name="IK f32 (fast math), 1 device", kind="ik", dtype="float32", N=args.ik_poses),
        dict(name="IK f32 (XLA atan2), 1 device", kind="ik", dtype="float32", N=args.ik_poses, patches=["exact_math"]),
        dict(name="IK f64, 1 device", kind="ik", dtype="float64", N=args.ik_poses),
        dict(name="IK numpy f64", kind="ik", dtype="float64", N=args.ik_poses, numpy=True),
        dict(name="primitives (10^7 elements)", kind="prims", dtype="float32", N=args.prim_elements),
    ]
    layouts = []
    if args.layouts:
        lp = [x for x in args.layout_patches.split(",") if x]
        lt = dict(dtype="float32", B=B, T=Tl, reps=3, patches=lp)
        tag = "".join(" + " + x for x in lp)
        for u in (1, 4, 8, 16):
            layouts.append(dict(name=f"scan(vmap) unroll {u}{tag}", kind="local", layout="scan_vmap", unroll=u, **lt))
        for u in (1, 8):
            layouts.append(dict(name=f"vmap(scan) unroll {u}{tag}", kind="local", layout="vmap_scan", unroll=u, **lt))
        for u in (1, 4, 8):
            layouts.append(dict(name=f"scan(vmap) unroll {u}, shard_map 2 devices{tag}", kind="local",
                                layout="scan_vmap", unroll=u, shard=True, devices=2, **lt))
        layouts.append(dict(name=f"engine f32 (same T){tag}", kind="engine", **lt))
        if not lp:
            for p in (["fast_trig"],):
                layouts.append(dict(name="engine f32 + " + " + ".join(p), kind="engine", **dict(lt, patches=p)))
        for b in (1024, 16384):  # tile per device: rows per chunk / 2
            layouts.append(dict(name=f"run_batch f32, 2 host devices, chunk {b}", kind="run_batch", devices=2,
                                dtype="float32", B=b, T=max(2, B * Tl // b)))
    prof = []
    if args.profile:
        for p in args.profile_patches.split(";"):
            p = [x for x in p.split(",") if x]
            prof.append(dict(name="profile engine f32" + "".join(" + " + x for x in p), kind="profile",
                             dtype="float32", B=B, T=args.profile_steps, patches=p))
    ratio = []
    if args.ratio:
        # One process each, interleaved rounds (_step_worker._run_ratio): the ratios the
        # issue asks for, from runs of the same minutes on the shared machine.
        ratio.append(dict(name="ratio: run_batch relay / numpy reference", kind="ratio", dtype="float32", B=B, T=T,
                          devices=2, reps=args.ratio_reps, numpy_steps=Tn))
        ratio.append(dict(name="ratio: run_batch gradient / relay", kind="ratio", dtype="float32", B=B // 2, T=T,
                          devices=2, reps=args.ratio_reps, numpy_steps=0,
                          cases={"relay": {"method": "relay"}, "gradient": {"method": "gradient", "params": {}}}))
    configs = ([] if args.no_main else main) + layouts + prof + ratio
    if args.baseline:
        # Side by side: every row also against another checkout's jaxik (e.g. the
        # integration branch), run right after it so both see the same machine load.
        base = os.path.abspath(args.baseline)
        configs = [c for cfg in configs for c in (cfg, dict(cfg, name=cfg["name"] + " [baseline]", root=base))
                   if not (c.get("root") and c.get("patches"))]
    return configs


def plan_gpu(args, n):
    """The same measurements on the ``n`` GPUs: 10^4..10^6 rows per device (T = --gpu-steps)."""
    T = args.gpu_steps
    out = []
    for per in (10**4, 10**5, 10**6):
        out.append(dict(name=f"run_batch f32, {per} rows/device", kind="run_batch", platform="gpu",
                        dtype="float32", B=per * n, T=T))
    for per in (10**4, 10**5, 10**6):
        out.append(dict(name=f"IK f32, {per} poses/device", kind="ik", platform="gpu", dtype="float32", N=per * n))
    out.append(dict(name="run_batch f64, 10^5 rows/device", kind="run_batch", platform="gpu", dtype="float64",
                    B=10**5 * n, T=T))
    return out


def gpu_or_exit():
    """``(GPU name, count)``, or a clear exit when JAX sees none (no CUDA jaxlib, no device).

    Asked in a subprocess so that this driver never holds GPU memory of its own."""
    code = "import jax; g = jax.devices('gpu'); print('GPU', len(g), g[0].device_kind)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("GPU ")]
    if proc.returncode != 0 or not line:
        why = (proc.stderr.strip().splitlines() or ["?"])[-1]
        sys.exit(f"bench_step.py --device gpu: no GPU visible to JAX ({why}). "
                 "Install jax[cuda12] on a machine with an NVIDIA GPU, or run without --device gpu.")
    _, n, name = line[0].split(" ", 2)
    return name, int(n)


def fmt_row(r):
    if "error" in r:
        return f"{r['name']:<56} ERROR: {r['error'][:120]}"
    rate = r.get("steps_per_s")
    rate_s = f"{rate / 1e6:8.3f} M/s" if rate else (f"{r['ik_per_s'] / 1e6:8.2f} M IK/s" if "ik_per_s" in r else "")
    size = f"B={r.get('B', '')} T={r.get('T', '')}" if "B" in r else (f"N={r['N']}" if "N" in r else "")
    cpu = f"{r['cpu_us_per_step']:6.3f} cpu-us/step" if "cpu_us_per_step" in r else " " * 17
    fus = f"  {r['fusions']} fusions" if "fusions" in r else ""
    return (f"{r['name']:<56} {size:<15} {rate_s:>14} {cpu}  compile {r.get('compile_s', 0):6.1f} s  "
            f"run {r.get('run_s', 0):7.2f} s (cpu {r.get('cpu_s', 0):7.2f})  RSS {r.get('peak_rss_mb', 0):6.0f} MB"
            f"{fus}  [{r.get('device', 'numpy')}, load {r.get('load_avg', 0):.1f}]")


def summarize(results, args):
    by = {r["name"]: r for r in results}
    rb, npy = by.get("run_batch f32, 2 host devices", {}), by.get("numpy reference f64", {})
    ik2 = by.get("IK f32 (fast math), 2 host devices", {})
    lines = []
    for name, r in by.items():
        if name.startswith("run_batch f32, 2 host devices") and "steps_per_s" in r:
            lines.append(f"{name}: {r['steps_per_s'] / 1e6:.2f} M trajectory-steps/s (target >= 6), "
                         f"{r['cpu_us_per_step']:.3f} CPU-us/step, compile {r['compile_s']:.1f} s (target <= 10), "
                         f"peak RSS {r['peak_rss_mb']:.0f} MB (target < 1024)")
    if "steps_per_s" in rb and "steps_per_s" in npy:
        lines.append(f"run_batch / numpy reference: {rb['steps_per_s'] / npy['steps_per_s']:.1f}x wall, "
                     f"{npy['cpu_us_per_step'] / rb['cpu_us_per_step']:.1f}x in CPU time")
    if "ik_per_s" in ik2:
        lines.append(f"IK f32 alone, 2 host devices: {ik2['ik_per_s'] / 1e6:.1f} M/s (target >= 40)")
    m1 = by.get(f"memory: engine f32 B={args.mem_batch} T={args.steps}", {})
    m10 = by.get(f"memory: engine f32 B={args.mem_batch} T={10 * args.steps}", {})
    if "peak_rss_mb" in m1 and "peak_rss_mb" in m10:
        lines.append(f"peak RSS at T and 10 T: {m1['peak_rss_mb']:.0f} MB -> {m10['peak_rss_mb']:.0f} MB "
                     f"({m10['peak_rss_mb'] / m1['peak_rss_mb']:.2f}x)")
    for r in results:
        if r["name"].endswith(" [baseline]"):
            cand = by.get(r["name"][: -len(" [baseline]")], {})
            key = "steps_per_s" if "steps_per_s" in r else "ik_per_s"
            if key in r and key in cand:
                ratio = cand[key] / r[key]
                cpu = (f", CPU time {r['cpu_us_per_step'] / cand['cpu_us_per_step']:.2f}x"
                       if "cpu_us_per_step" in r and "cpu_us_per_step" in cand else "")
                lines.append(f"{cand['name']}: {ratio:.2f}x the baseline (wall){cpu}")
    lay = [r for r in results if r.get("kind") == "local" and "steps_per_s" in r]
    if lay:
        best = max(lay, key=lambda r: r["steps_per_s"])
        lines.append(f"fastest local layout: {best['name']} at {best['steps_per_s'] / 1e6:.2f} M/s")
    return lines


def _cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "?"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=4096, help="trajectories B (default 4096)")
    ap.add_argument("--steps", type=int, default=3000, help="time steps T (default 3000)")
    ap.add_argument("--numpy-steps", type=int, default=100, help="steps for the NumPy reference (default 100)")
    ap.add_argument("--layout-steps", type=int, default=300, help="steps for the layout runs (default 300)")
    ap.add_argument("--mem-batch", type=int, default=512, help="B of the T vs 10 T memory runs (default 512)")
    ap.add_argument("--ik-poses", type=int, default=1 << 20, help="poses for the IK-alone runs")
    ap.add_argument("--prim-elements", type=int, default=10**7, help="elements for the primitive timings")
    ap.add_argument("--profile-steps", type=int, default=50, help="steps of the profiled run")
    ap.add_argument("--profile-patches", default="",
                    help="';'-separated patch sets (each ','-separated) to profile, e.g. ';fast_trig'")
    ap.add_argument("--layout-patches", default="",
                    help="','-separated experimental patches applied to every layout run (e.g. fast_trig)")
    ap.add_argument("--baseline", metavar="ROOT",
                    help="also run every row against the jaxik of this checkout (e.g. /work/main), side by side")
    ap.add_argument("--device", choices=("cpu", "gpu"), default="cpu",
                    help="gpu: the run_batch and IK measurements on the GPUs, 10^4..10^6 rows per device")
    ap.add_argument("--gpu-steps", type=int, default=1000, help="time steps T of the GPU run_batch rows")
    ap.add_argument("--layouts", action="store_true", help="also time layouts, unrolls, sharding, math variants")
    ap.add_argument("--profile", action="store_true", help="also profile which fused kernels dominate")
    ap.add_argument("--ratio", action="store_true",
                    help="also the same-process ratios: run_batch relay / NumPy reference, gradient / relay")
    ap.add_argument("--ratio-reps", type=int, default=3, help="interleaved rounds of each --ratio row (default 3)")
    ap.add_argument("--no-main", action="store_true", help="skip the main table (with --layouts / --profile / --ratio)")
    ap.add_argument("--only", help="run only configurations whose name contains this text")
    ap.add_argument("--quick", action="store_true", help="smoke run: B=256, T=100, small IK and primitive sizes")
    ap.add_argument("--timeout", type=int, default=3600, help="seconds per configuration")
    ap.add_argument("--out", default=str(HERE / "results" / "bench_step.json"))
    args = ap.parse_args(argv)
    if args.worker:
        worker_main(json.loads(args.worker))
        return
    if args.quick:
        args.batch, args.steps, args.numpy_steps, args.layout_steps = 256, 100, 20, 50
        args.mem_batch, args.ik_poses, args.prim_elements, args.profile_steps = 64, 1 << 14, 10**5, 10
    gpu = gpu_or_exit() if args.device == "gpu" else None
    configs = plan_gpu(args, gpu[1]) if gpu else plan(args)
    if args.only:
        configs = [c for c in configs if args.only in c["name"]]
    meta = dict(load_avg_start=os.getloadavg(), cpus=os.cpu_count(), argv=sys.argv[1:], gpu=gpu,
                cpu_model=_cpu_model(), started=time.strftime("%Y-%m-%d %H:%M:%S %Z"))
    print(f"# {meta['started']}  {meta['cpu_model']} x{meta['cpus']}  GPU {gpu or 'none'}  "
          f"load {meta['load_avg_start']}", flush=True)
    results = []
    for cfg in configs:
        res = run_config(cfg, args.timeout)
        res["load_avg"] = os.getloadavg()[0]
        results.append(res)
        print(fmt_row(res), flush=True)
        if res.get("kind") == "prims" and "gelem_per_s" in res:
            for fn, v in res["gelem_per_s"].items():
                print(f"    {fn:<7} fast {v['fast_f32']:6.3f}  jnp {v['jnp_f32']:6.3f}  numpy {v['numpy_f32']:6.3f}  G elem/s")
        if res.get("kind") == "ratio" and "cases" in res:
            for n, c in res["cases"].items():
                print(f"    {n:<9} {c['M_per_s_median']:7.3f} M/s median (best {c['M_per_s_best']:.3f}), "
                      f"{c['cpu_us_per_step']:.3f} cpu-us/step")
            print("    " + ", ".join(f"{k} {v:.2f}x" for k, v in res["ratios"].items()))
        if res.get("kind") == "profile" and "kernels" in res:
            print(f"    sum of kernels {res['kernel_us_per_step']:.0f} us/step over {res['n_kernels']} kernels; by stage:")
            for st, us in res["stage_us_per_step"].items():
                print(f"    {us:8.1f} us  {st}")
            print("    top kernels:")
            for k in res["kernels"]:
                print(f"    {k['us_per_step']:8.1f} us  {k['kernel']:<34} {k['shape']:<22} {k['ops']}")
    summary = summarize(results, args)
    print("\n".join(["", *summary]))
    meta["load_avg_end"] = os.getloadavg()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(dict(meta=meta, results=results, summary=summary), indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
