"""Multi-process and multi-device runs give the single-process, single-device rows exactly.

The subprocess tests run ``run_sweep.py`` as a user would, on a tiny sweep (24
trajectories x 3 settings in chunks of 16: 5 chunks), every process with one CPU
device, sharing one persistent compile cache so that only the first compiles.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import pandas as pd
import pytest

from jaxik.runs import _distributed as dist

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "run_sweep.py"

TINY = """\
name = "tiny"
seed = 3
trajectories = 24
dt = 0.01
steps = 200
dtype = "float32"
chunk_size = 16

[family]
name = "seed_like"

[[group]]
label = "fixed"
method = "fixed"

[[group]]
label = "relay"
method = "relay"
[group.grid]
J_th = [0.85, 0.9]
"""
N_CHUNKS = 5  # ceil(24 * 3 / 16)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def box(tmp_path_factory):
    """Sweep files, the environment of every subprocess, and one single-process run."""
    root = tmp_path_factory.mktemp("dist")
    sweep = root / "tiny.toml"
    sweep.write_text(TINY)
    other = root / "other.toml"
    other.write_text(TINY.replace("seed = 3", "seed = 4"))
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    # Heartbeat 8 s: after process 1 is killed, process 0 must still finish its share,
    # which compiles one kernel per method (fixed, relay) on a loaded 2-core machine.
    env.update(JAXIK_CACHE=os.environ["JAXIK_CACHE"], JAX_NUM_CPU_DEVICES="1",
               PYTHONUNBUFFERED="1", JAXIK_HEARTBEAT_S="8")
    box = {"root": root, "sweep": sweep, "other": other, "env": env}
    single = root / "single"
    r = cli(box, "--out", single)
    assert r.returncode == 0, r.stderr
    box["single"] = single
    box["runs"] = pd.read_parquet(single / "runs.parquet")
    return box


# main: run_sweep.py's main in this process (tests/conftest.py).


def slurm_job_id() -> int:
    """A job id whose coordinator port (JAX's SLURM rule: 61440 + id % 4096) is free."""
    for job in range(os.getpid() % 4096, os.getpid() % 4096 + 4096):
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", 61440 + job % 4096))
                return job
            except OSError:
                continue
    raise RuntimeError("no free port in 61440..65535")


def cli(box, *args, sweep=None, env=None, **popen):
    cmd = [sys.executable, str(CLI), str(sweep or box["sweep"]), "--no-recording", "--no-report", "--quiet",
           *map(str, args)]
    env = {**box["env"], **(env or {})}
    if popen:
        return subprocess.Popen(cmd, env=env, text=True, **popen)
    return subprocess.run(cmd, env=env, text=True, capture_output=True, timeout=300)


def multi(box, n, *args, sweeps=None, slurm=False):
    """Start ``n`` processes; returns the Popen objects (stderr piped, stdout to a file).

    ``slurm``: as ``srun -n N`` would, with SLURM's variables and ``--distributed auto``
    (JAX derives the coordinator, localhost here, from them)."""
    port = free_port()
    job = slurm_job_id() if slurm else None
    procs = []
    for i in range(n):
        if slurm:
            env = {"SLURM_JOB_ID": str(job), "SLURM_STEP_NODELIST": "localhost", "SLURM_NTASKS": str(n),
                   "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i), "SLURM_STEP_TASKS_PER_NODE": str(n)}
            how = ["--distributed", "auto"]
        else:
            env = {}
            how = ["--coordinator", f"127.0.0.1:{port}", "--num-processes", n, "--process-id", i]
        log = open(box["root"] / f"stdout-{port}-{i}.log", "w")  # noqa: SIM115 - closed with the process
        procs.append(cli(box, *args, *how, "--connect-timeout", 30, sweep=sweeps[i] if sweeps else None, env=env,
                         stdout=log, stderr=subprocess.PIPE))
    return procs


def finish(procs, timeout=180):
    out = []
    for p in procs:
        _, err = p.communicate(timeout=timeout)
        out.append((p.returncode, err))
    return out


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ results
def test_two_processes_equal_one_row_for_row(box):
    out = box["root"] / "two"
    results = finish(multi(box, 2, "--out", out))
    for i, (rc, err) in enumerate(results):
        assert rc == 0, f"process {i}: {err}"
    # Each process took its share of the 5 chunks: 0, 2, 4 and 1, 3.
    assert "3 of 5 pending chunk(s)" in results[0][1]
    assert "2 of 5 pending chunk(s)" in results[1][1]
    names = [f"seed_like-{c:05d}.parquet" for c in range(N_CHUNKS)]
    assert sorted(p.name for p in (out / "parts").glob("*.parquet")) == names
    # Each process recorded its own parts in the manifest (one entry file per part).
    assert sorted(p.name for p in (out / "parts" / "manifest").iterdir()) == [f"{n}.json" for n in names]
    runs = pd.read_parquet(out / "runs.parquet")
    assert len(runs) == 72 and runs["row"].tolist() == list(range(72))
    pd.testing.assert_frame_equal(runs, box["runs"], check_exact=True)
    meta = json.loads((out / "meta.json").read_text())
    assert meta["process_count"] == 2 and meta["rows"] == 72
    assert (out / "summary.csv").is_file()


def test_rows_are_bit_identical_whatever_the_chunks_devices_and_processes(box):
    # Issue 10 item 10: every kernel call has the same shape (jaxik.engine._kernel.TILE rows per
    # device), so a row does not depend on where it falls. Before fixed tiles, chunks of 8
    # against 48 differed in 92 of 320 rows and 1 against 2 devices in 11.
    import jaxik
    from jaxik.runs._sweep import parse_sweep

    devices = jax.local_devices()
    if len(devices) < 2:
        pytest.skip("needs 2 local devices (tests/conftest.py asks for 2 CPU devices)")
    sweep = parse_sweep(TINY)
    settings = sweep.build_settings()
    # The reference: one process with one device, chunks of 16, through the CLI (the test
    # above shows two processes equal it row for row).
    ref = box["runs"]
    kw = dict(seed=sweep.seed, steps=sweep.steps, dt=sweep.dt, dtype=sweep.dtype, hold=sweep.hold)
    for n_dev in (1, 2):
        for chunk in (5, 16, 72):  # odd and short chunks, the plan's own, one chunk for all
            df = jaxik.run_batch("seed_like", sweep.trajectories, settings, devices=devices[:n_dev],
                                 chunk_size=chunk, **kw)
            cols = [c for c in df.columns if c in ref.columns]
            assert len(cols) > 80 and len(df) == 72 and df["clean"].nunique() == 2  # every column, varied rows
            pd.testing.assert_frame_equal(df[cols], ref[cols], check_exact=True, check_dtype=False,
                                          obj=f"{n_dev} device(s), chunk_size {chunk}")


def test_killed_process_chunks_are_redone_on_resume(box):
    # Launched as under SLURM (srun ... --distributed auto), to cover the auto-detection too.
    out = box["root"] / "killed"
    p0, p1 = multi(box, 2, "--out", out, slurm=True)
    # Kill process 1 once the sweep is agreed, before it has compiled anything.
    deadline = time.monotonic() + 120
    line = ""
    while "agreed" not in line and time.monotonic() < deadline:
        line = p1.stderr.readline()
        if not line and p1.poll() is not None:
            break
    assert "agreed" in line, "process 1 never reached the agreement"
    p1.send_signal(signal.SIGKILL)
    # Process 0 computes its share, then the runtime stops it (no heartbeat from process 1).
    (rc0, err0), (rc1, _) = finish([p0, p1], timeout=120)
    assert rc1 == -signal.SIGKILL
    assert rc0 != 0, err0
    assert not (out / "runs.parquet").exists()
    parts = sorted(p.name for p in (out / "parts").glob("*.parquet"))
    # Only process 0's share (chunks 0, 2, 4), and at least its first chunk: the runtime stops it
    # when process 1's heartbeat is missed, which on a loaded machine can come before its last chunk.
    share = [f"seed_like-{c:05d}.parquet" for c in (0, 2, 4)]
    assert parts and set(parts) <= set(share) and parts[0] == share[0], parts
    # A part whose manifest entry process 0 had not written when the runtime stopped it (a
    # loaded machine can stop it between the two) is recomputed on resume, by design.
    recorded = [c for c in (0, 2, 4) if (out / "parts" / "manifest" / f"seed_like-{c:05d}.parquet.json").is_file()
                and (out / "parts" / f"seed_like-{c:05d}.parquet").is_file()]
    # A half-written part of a killed process is never taken for a finished one.
    (out / "parts" / "seed_like-00001.parquet.tmp").write_bytes(b"PAR1 truncated")

    # Resumed by one process (any number will do: the missing chunks are shared out anew).
    r = cli(box, "--resume", out)
    assert r.returncode == 0, r.stderr
    # Every chunk but those process 0 finished and recorded: 1 and 3, and any of 0, 2, 4 it did not.
    assert json.loads((out / "meta.json").read_text())["computed_chunks"] == 5 - len(recorded), r.stderr
    runs = pd.read_parquet(out / "runs.parquet")
    assert not runs.duplicated(["family", "trajectory", "setting"]).any()
    pd.testing.assert_frame_equal(runs, box["runs"], check_exact=True)


# ------------------------------------------------------------------ bad input
def test_bad_input_is_refused_with_exit_code_2_and_nothing_overwritten(box, main, capsys):
    root = box["root"]
    victim = root / "victim"  # a finished run that no refused command may touch
    victim.mkdir()
    for name, data in snapshot(box["single"]).items():
        (victim / name).parent.mkdir(parents=True, exist_ok=True)
        (victim / name).write_bytes(data)
    before = snapshot(victim)
    dead_port = free_port()
    pipes = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # Processes only where the runtime is joined (the others are refused before JAX starts,
    # so they run in this process, without an interpreter start and import each).
    running = {
        "unreachable": cli(box, "--out", root / "unreachable", "--coordinator", f"127.0.0.1:{dead_port}",
                           "--num-processes", 2, "--process-id", 1, "--connect-timeout", 3, **pipes),
        # A fresh process: the platform is chosen before JAX's backends start.
        "gpu": cli(box, "--out", root / "gpu", "--device", "gpu", **pipes),
    }
    mismatched = multi(box, 2, "--out", victim, "--force", sweeps=[box["sweep"], box["other"]])
    quick = {
        "id_high": ("--out", root / "x", "--coordinator", "127.0.0.1:1", "--num-processes", 2, "--process-id", 2),
        "id_negative": ("--out", root / "x", "--coordinator", "127.0.0.1:1", "--num-processes", 2,
                        "--process-id", -1),
        "no_out": ("--coordinator", "127.0.0.1:1", "--num-processes", 2, "--process-id", 0),
        "other_sweep_resume": ("--resume", victim),
    }
    res = {}
    for key, args in quick.items():
        sweep = box["other"] if key == "other_sweep_resume" else box["sweep"]
        rc = main([str(sweep), "--no-recording", "--no-report", "--quiet", *map(str, args)])
        res[key] = (rc, capsys.readouterr().err)
    res.update({k: (p.wait(timeout=120), p.stderr.read()) for k, p in running.items()})
    (rc0, err0), (rc1, err1) = finish(mismatched)

    for key, (rc, err) in res.items():
        assert rc == 2, f"{key}: exit {rc}: {err}"
        assert "run_sweep.py: error:" in err and "Traceback" not in err, f"{key}: {err}"
    assert "could not reach the coordinator" in res["unreachable"][1]
    assert "must lie in [0, 2)" in res["id_high"][1] and "must lie in [0, 2)" in res["id_negative"][1]
    assert "needs --out" in res["no_out"][1]
    assert "written by a different sweep" in res["other_sweep_resume"][1]
    if not dist._cuda_plugin_installed():  # noqa: SLF001
        assert "--device gpu: no CUDA build of jaxlib is installed" in res["gpu"][1]
    assert (rc0, rc1) == (2, 2), (err0, err1)
    assert "process 1 runs a different sweep" in err0
    assert "process 0 stopped the run" in err1 and "different sweep" in err1
    for name in ("unreachable", "gpu"):
        assert not (root / name).exists()
    assert snapshot(victim) == before


# ------------------------------------------------------------------ pieces
class FakeClient:
    """The runtime's key-value store, in memory, shared by threads."""

    def __init__(self):
        self.kv = {}
        self.cv = threading.Condition()

    def key_value_set(self, key, value):
        with self.cv:
            assert key not in self.kv, f"{key} set twice"
            self.kv[key] = value
            self.cv.notify_all()

    def blocking_key_value_get(self, key, ms):
        with self.cv:
            if not self.cv.wait_for(lambda: key in self.kv, ms / 1000):
                raise TimeoutError(f"DEADLINE_EXCEEDED: {key}")
            return self.kv[key]


def run_group(fingerprints, prepare, after=None):
    """Run :meth:`Group.agree` (and ``after``) in one thread per process."""
    client = FakeClient()
    results = [None] * len(fingerprints)

    def one(p):
        g = dist.Group(process_id=p, num_processes=len(fingerprints), timeout_s=5, _client=client)
        try:
            pending = g.agree(fingerprints[p], prepare)
            results[p] = ("ok", g.share(pending))
            if after:
                after(g)
        except dist.DistributedError as e:
            results[p] = ("error", str(e))

    threads = [threading.Thread(target=one, args=(p,)) for p in range(len(fingerprints))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    return results


def test_group_shares_the_pending_tasks_of_process_0():
    calls = []

    def prepare():
        calls.append(1)
        return [1, 4, 5, 6, 9, 11, 12]

    res = run_group(["f", "f", "f"], prepare)
    assert calls == [1]  # only process 0 prepares the folder
    assert res == [("ok", [1, 6, 12]), ("ok", [4, 9]), ("ok", [5, 11])]


def test_group_mismatch_stops_everyone_before_the_folder_is_touched():
    touched = []
    res = run_group(["aaaa", "aaaa", "bbbb"], lambda: touched.append(1) or [0])
    assert touched == []
    assert res[0][0] == "error" and "process 2 runs a different sweep (fingerprint bbbb" in res[0][1]
    assert res[1] == ("error", f"process 0 stopped the run: {res[0][1]}")
    assert res[2][0] == "error"


def test_group_reports_a_failed_process_to_process_0():
    def after(g):
        if g.process_id == 1:
            g.abort("out of memory")
        elif g.process_id == 2:
            g.done()
        else:
            g.wait_all()

    res = run_group(["f"] * 3, lambda: [0, 1, 2], after=after)
    assert res[0][0] == "error"
    assert res[0][1].startswith("process 1 failed: out of memory;") and "--resume" in res[0][1]


def test_group_prepare_failure_reaches_the_others():
    def prepare():
        raise dist.DistributedError("output folder exists")

    res = run_group(["f", "f"], prepare)
    assert res[0] == ("error", "output folder exists")
    assert res[1] == ("error", "process 0 stopped the run: output folder exists")


def test_cpu_devices_follow_the_cores_a_process_may_use(monkeypatch):
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: set(range(8)))
    f = dist.cpu_devices_per_process
    assert f(None, None, {}) == 8
    assert f("127.0.0.1:1234", 2, {}) == 4  # two local processes share the host
    assert f("localhost:1234", 3, {}) == 2
    assert f("10.0.0.1:1234", 2, {}) == 8  # another host: nothing known to share with
    assert f("10.0.0.1:1234", 2, {"SLURM_STEP_TASKS_PER_NODE": "2(x3)"}) == 4
    assert f("127.0.0.1:1234", 2, {"JAX_NUM_CPU_DEVICES": "1"}) is None  # the user's choice
    assert f(None, None, {"XLA_FLAGS": "--xla_force_host_platform_device_count=3"}) is None
    monkeypatch.setattr(os, "sched_getaffinity", lambda _: {0, 1, 2})  # bound by taskset or SLURM
    assert f("127.0.0.1:1234", 2, {}) == 3


def test_coordinator_address_is_checked():
    assert dist.split_address("node-1:8476") == ("node-1", 8476)
    assert dist.split_address("[::1]:8476") == ("::1", 8476)
    assert dist.is_loopback("::1") and dist.is_loopback("127.0.0.2") and not dist.is_loopback("10.1.2.3")
    for bad in ("node-1", "node-1:", ":8476", "node-1:x", "node-1:70000"):
        with pytest.raises(ValueError, match="HOST:PORT"):
            dist.split_address(bad)
