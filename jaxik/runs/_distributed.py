"""Several processes (hosts) sharing one sweep through JAX's own multi-process runtime.

``jax.distributed.initialize`` connects the processes to a coordinator (process 0);
its key-value store carries a small handshake, and the work itself needs no
collectives: rows never interact, so each process computes a disjoint, deterministic
share of the chunks on its local devices and writes its own part files into the
shared output folder.

The handshake (keys under ``jaxik/``), in order:

1. every process ``p > 0`` publishes ``hello/p``: its sweep fingerprint and process
   count (or the error that stopped it, e.g. no GPU);
2. process 0 compares them with its own; only if all agree does it prepare the output
   folder (so a mismatched sweep overwrites nothing) and publish ``go``: the list of
   chunks still missing, which every process then shares out as ``pending[p::N]``
   (a resumed run spreads the missing chunks over all processes, and a process that
   is fast to start cannot change what a slow one sees on disk);
3. every process ``p > 0`` publishes ``done/p`` (``ok``, or why it failed); process 0
   waits for all, then merges.

Failures and what they do (the runtime's own behaviour, not ours to change):

- A process that is killed (``kill -9``, OOM, a lost node) stops sending heartbeats;
  after ``heartbeat_timeout`` (JAX's default 100 s, ``JAXIK_HEARTBEAT_S`` to change)
  the runtime terminates every other process. Part files are written atomically, so
  ``--resume`` afterwards computes exactly the missing chunks.
- JAX's preemption notifier would swallow ``SIGTERM`` (``scancel``, ``timeout``); it is
  switched off so that ``SIGTERM`` stops a process as it stops any program.
- A process that never joins, or a coordinator that cannot be reached, makes the
  runtime abort the process from C++; a watchdog turns that into a clear message and
  exit code 2 just before the runtime's own timeout.
- Processes shut down together (the runtime's shutdown barrier): the others wait for
  process 0 to finish merging, however long it takes, instead of the runtime's default
  of 5 minutes, after which it would abort every process, process 0 mid-merge.
"""

from __future__ import annotations

import contextlib
import ipaddress
import json
import os
import re
import socket
import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

EXIT_USAGE = 2
FOREVER_S = 7 * 24 * 3600  # "no timeout", within the runtime's 32-bit milliseconds
_PREFIX = "jaxik/"


class DistributedError(RuntimeError):
    """A multi-process run that cannot proceed (coordinator, ids, mismatched sweeps)."""


class DeviceError(DistributedError):
    """The requested platform (``--device gpu``) is not available."""


def _first_line(e: BaseException, n: int = 300) -> str:
    text = str(e).strip()
    return (text.splitlines()[0][:n] if text else type(e).__name__)


def split_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``[v6]:PORT``) into host and port; ``ValueError`` otherwise."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"coordinator address {address!r} must be HOST:PORT with a port in 1..65535")
    return host.strip("[]"), int(port)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (so every process of the run is local)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _slurm_tasks_on_node(env) -> int | None:
    for key in ("SLURM_NTASKS_PER_NODE", "SLURM_STEP_TASKS_PER_NODE", "SLURM_TASKS_PER_NODE"):
        m = re.match(r"\d+", env.get(key, ""))
        if m and int(m.group()) > 0:
            return int(m.group())
    return None


def cpu_devices_per_process(coordinator: str | None = None, num_processes: int | None = None,
                            environ=None) -> int | None:
    """How many CPU devices this process should ask JAX for: one per core it may use.

    ``None`` where the user chose already (``XLA_FLAGS`` with a host device count, or
    ``JAX_NUM_CPU_DEVICES``). The cores are those this process may run on (taskset,
    cgroups, SLURM's binding); where nothing binds the processes, the cores of the host
    are shared among the processes placed on it: all ``num_processes`` with a loopback
    coordinator (a loopback coordinator cannot be reached from another host), SLURM's
    tasks per node otherwise.
    """
    env = os.environ if environ is None else environ
    if "xla_force_host_platform_device_count" in env.get("XLA_FLAGS", "") or env.get("JAX_NUM_CPU_DEVICES"):
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cores = os.cpu_count() or 1
    local = 1
    if cores >= (os.cpu_count() or cores):  # not bound to a subset of the cores
        if coordinator and num_processes:
            with contextlib.suppress(ValueError):
                if is_loopback(split_address(coordinator)[0]):
                    local = num_processes
        if local == 1:
            local = _slurm_tasks_on_node(env) or 1
    return max(1, cores // local)


def _cuda_plugin_installed() -> bool:
    import importlib.metadata
    import importlib.util

    names = {ep.name for ep in importlib.metadata.entry_points(group="jax_plugins")}
    if any("cuda" in n for n in names):
        return True
    return any(importlib.util.find_spec(m) is not None for m in ("jax_cuda12_plugin", "jax_cuda13_plugin"))


_NO_GPU = ("--device gpu: {why}. Install the CUDA build of jaxlib with pip install -e '.[cuda]' on a machine with "
           "an NVIDIA GPU and driver, or run on the CPU with --device cpu")


def select_device(device: str | None, coordinator: str | None = None, num_processes: int | None = None) -> None:
    """Point JAX at ``device`` (``"cpu"``, ``"gpu"`` or ``None``: JAX's choice) before its
    backends start, and give the CPU one device per usable core."""
    import jax

    if device not in (None, "cpu", "gpu"):
        raise DeviceError(f"--device {device!r}: must be cpu or gpu")
    if device == "gpu":
        if not _cuda_plugin_installed():
            raise DeviceError(_NO_GPU.format(why="no CUDA build of jaxlib is installed"))
        jax.config.update("jax_platforms", "cuda")
    elif device == "cpu":
        jax.config.update("jax_platforms", "cpu")
    n = cpu_devices_per_process(coordinator, num_processes)
    if n is not None:
        jax.config.update("jax_num_cpu_devices", n)


def check_devices(device: str | None) -> list:
    """Start JAX's backends and return the local devices; ``DeviceError`` if the platform
    asked for has none."""
    import jax

    try:
        devices = jax.local_devices()
    except Exception as e:  # noqa: BLE001 - a missing platform surfaces as several error types
        why = f"JAX could not start its CUDA backend ({_first_line(e)})" if device == "gpu" else None
        raise DeviceError(_NO_GPU.format(why=why) if why else f"JAX could not start its backend: {_first_line(e)}") from None
    if device == "gpu" and jax.default_backend() != "gpu":
        raise DeviceError(_NO_GPU.format(why=f"JAX found no GPU (backend {jax.default_backend()!r})"))
    return devices


@dataclass
class Group:
    """This process's place in a run, and the handshake with the others."""

    process_id: int = 0
    num_processes: int = 1
    timeout_s: float = 60
    _client: object | None = None
    _sent: set = field(default_factory=set)
    _closed: bool = False

    @property
    def multi(self) -> bool:
        return self.num_processes > 1

    # -------------------------------------------------------- key-value store
    def _set(self, key: str, value: str) -> None:
        if self._client is not None and key not in self._sent:
            self._sent.add(key)
            self._client.key_value_set(_PREFIX + key, value)

    def _wait(self, key: str, timeout_s: float | None, what: str) -> str:
        ms = int(1000 * min(timeout_s if timeout_s is not None else FOREVER_S, FOREVER_S))
        try:
            return self._client.blocking_key_value_get(_PREFIX + key, ms)
        except Exception as e:  # noqa: BLE001 - the runtime raises its own error types
            raise DistributedError(f"gave up waiting for {what} after {ms / 1000:.0f} s ({_first_line(e, 200)})") from None

    # -------------------------------------------------------- handshake
    def agree(self, fingerprint: str, prepare: Callable[[], Sequence[int]], out: Path | None = None) -> list[int]:
        """Check that every process runs the same sweep, let process 0 ``prepare`` the
        output folder, and return the indices of the tasks still to compute (as process 0
        saw them once the folder was ready). Share them out with :meth:`share`."""
        if not self.multi:
            return list(prepare())
        if self.process_id == 0:
            bad = []
            for p in range(1, self.num_processes):
                hello = json.loads(self._wait(f"hello/{p}", self.timeout_s, f"process {p} to check in"))
                if "error" in hello:
                    bad.append(f"process {p} failed: {hello['error']}")
                elif hello["num_processes"] != self.num_processes:
                    bad.append(f"process {p} was started with --num-processes {hello['num_processes']}, "
                               f"process 0 with {self.num_processes}")
                elif hello["fingerprint"] != fingerprint:
                    bad.append(f"process {p} runs a different sweep (fingerprint {hello['fingerprint']}, "
                               f"process 0's {fingerprint}): every process must run the same sweep file and options")
            if bad:
                msg = "; ".join(bad) + "; nothing was written"
                self._set("go", json.dumps({"error": msg}))
                raise DistributedError(msg)
            try:
                pending = [int(i) for i in prepare()]
            except Exception as e:
                self._set("go", json.dumps({"error": str(e)}))
                raise
            self._set("go", json.dumps({"pending": pending}))
        else:
            self._set(f"hello/{self.process_id}",
                      json.dumps({"fingerprint": fingerprint, "num_processes": self.num_processes}))
            go = json.loads(self._wait("go", self.timeout_s, "process 0 to prepare the output folder"))
            if "error" in go:
                raise DistributedError(f"process 0 stopped the run: {go['error']}")
            pending = go["pending"]
            if out is not None:
                self._check_shared(Path(out), fingerprint)
        print(f"process {self.process_id}/{self.num_processes}: sweep {fingerprint} agreed, "
              f"{len(self.share(pending))} of {len(pending)} pending chunk(s) are this process's",
              file=sys.stderr, flush=True)
        return pending

    def _check_shared(self, out: Path, fingerprint: str) -> None:
        meta = out / "meta.json"
        try:
            recorded = json.loads(meta.read_text()).get("fingerprint")
        except (OSError, ValueError):
            recorded = None
        if recorded != fingerprint:
            raise DistributedError(f"{meta} is missing or not this sweep's on process {self.process_id}'s host: "
                                   f"--out must name the same folder, on a file system shared by every process")

    def share(self, items: Sequence) -> list:
        """This process's deterministic share: every ``num_processes``-th item."""
        return list(items)[self.process_id::self.num_processes]

    def done(self) -> None:
        """Report this process's chunks written."""
        if self.multi and self.process_id != 0:
            self._set(f"done/{self.process_id}", "ok")

    def abort(self, reason: str) -> None:
        """Tell the others why this process stops, on every key it still owes them."""
        if not self.multi or self._client is None:
            return
        try:
            if self.process_id == 0:
                self._set("go", json.dumps({"error": reason}))
            else:
                self._set(f"hello/{self.process_id}", json.dumps({"error": reason}))
                self._set(f"done/{self.process_id}", f"failed: {reason}")
        except Exception:  # noqa: BLE001 - reporting a failure must not mask it
            pass

    def wait_all(self, timeout_s: float | None = None) -> None:
        """Process 0: wait until every other process has written its chunks."""
        failed = []
        for p in range(1, self.num_processes):
            status = self._wait(f"done/{p}", timeout_s, f"process {p} to finish its chunks")
            if status != "ok":
                failed.append(f"process {p} {status}")
        if failed:
            raise DistributedError("; ".join(failed) + "; the chunks finished so far are kept, "
                                   "complete the run with --resume")

    def close(self) -> None:
        """Leave the runtime (every process together: see the module's docstring)."""
        if self._closed:
            return
        self._closed = True
        if self._client is None:
            return
        self.abort("stopped before finishing its chunks (interrupted?)")
        import jax

        with contextlib.suppress(Exception):  # shutting down after a failure must not mask it
            jax.distributed.shutdown()


@contextlib.contextmanager
def _watchdog(seconds: float, message: Callable[[], str]):
    """Exit with ``message`` and code 2 if the block has not returned after ``seconds``:
    the runtime aborts the process from C++ where it gives up connecting, a state that no
    Python ``except`` sees."""
    finished = threading.Event()

    def fire():
        if not finished.is_set():
            prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "jaxik"
            print(f"{prog}: error: {message()}", file=sys.stderr, flush=True)
            os._exit(EXIT_USAGE)

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        finished.set()
        timer.cancel()


def _reachable(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=1.0):
            return True
    except OSError:
        return False


def _join_timeout_message(coordinator, num_processes, process_id, timeout_s) -> str:
    if coordinator is None:
        return (f"the processes of the auto-detected cluster did not all join within {timeout_s} s "
                f"(raise --connect-timeout if they start slowly)")
    host, port = split_address(coordinator)
    if process_id == 0:
        others, them = ("process 1", "it") if num_processes == 2 else (f"processes 1..{num_processes - 1}", "them")
        return (f"{others} did not join the coordinator {coordinator} within {timeout_s} s: start {them} with "
                f"--coordinator {coordinator} --num-processes {num_processes}, or raise --connect-timeout")
    if not _reachable(host, port):
        return (f"could not reach the coordinator {coordinator} within {timeout_s} s: nothing accepts connections "
                f"there (start process 0 with --process-id 0 there, check the host, port and firewall, "
                f"or raise --connect-timeout)")
    return (f"the coordinator {coordinator} answers but the run did not start within {timeout_s} s: every one of "
            f"the {num_processes} processes must be started with the same --coordinator and --num-processes")


def check_process_args(coordinator: str | None, num_processes: int | None, process_id: int | None,
                       mode: str | None) -> bool:
    """The multi-process options, checked before JAX starts (:class:`DistributedError`);
    returns whether they ask for several processes."""
    if mode not in (None, "auto"):
        raise DistributedError(f"--distributed {mode!r}: the only mode is 'auto'")
    given = any(v is not None for v in (coordinator, num_processes, process_id))
    if given:
        if coordinator is None or num_processes is None or process_id is None:
            raise DistributedError("a multi-process run needs --coordinator, --num-processes and --process-id together")
        if num_processes < 1:
            raise DistributedError(f"--num-processes {num_processes}: must be >= 1")
        if not 0 <= process_id < num_processes:
            raise DistributedError(f"--process-id {process_id}: must lie in [0, {num_processes})")
        try:
            split_address(coordinator)
        except ValueError as e:
            raise DistributedError(f"--coordinator: {e}") from None
    return given or mode is not None


def start(coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None,
          mode: str | None = None, timeout_s: float = 60, device: str | None = None) -> Group:
    """Select the platform, join the multi-process runtime if asked, and start JAX's backends.

    Args:
        coordinator: ``HOST:PORT`` of process 0 (which listens there), or ``None``.
        num_processes, process_id: this run's size and this process's id in ``[0, N)``.
        mode: ``"auto"`` to let ``jax.distributed.initialize()`` detect the cluster (SLURM,
            Open MPI, TPU pods), or ``None``.
        timeout_s: how long to wait for the coordinator and the other processes.
        device: ``"cpu"``, ``"gpu"`` or ``None`` (JAX's choice).

    Returns a single-process :class:`Group` when neither ``coordinator`` nor ``mode`` is
    given. Raises :class:`DistributedError` (or :class:`DeviceError`) with a message meant
    for the user; the caller exits with code 2.
    """
    import jax
    from jax._src import xla_bridge

    multi = coordinator is not None or mode is not None
    if xla_bridge.backends_are_initialized():  # noqa: SLF001 - e.g. main() called from a Python session
        if multi:
            raise DistributedError("a multi-process run must join the runtime before anything starts JAX's "
                                   "backends: run it as its own process")
        check_devices(device)
        return Group(timeout_s=timeout_s)
    check_process_args(coordinator, num_processes, process_id, mode)
    select_device(device, coordinator, num_processes)
    group = Group(timeout_s=timeout_s)
    if multi:
        from jax._src import distributed as _d

        jax.config.update("jax_enable_preemption_service", False)
        heartbeat = int(os.environ.get("JAXIK_HEARTBEAT_S", "100"))
        kwargs = dict(initialization_timeout=int(timeout_s) + 30, heartbeat_timeout_seconds=heartbeat,
                      shutdown_timeout_seconds=FOREVER_S)
        if mode != "auto":
            kwargs.update(coordinator_address=coordinator, num_processes=num_processes, process_id=process_id)
        with _watchdog(timeout_s, lambda: _join_timeout_message(coordinator, num_processes, process_id, timeout_s)):
            try:
                jax.distributed.initialize(**kwargs)
            except Exception as e:  # noqa: BLE001 - the runtime raises its own error types
                msg = _first_line(e)
                if mode == "auto" and coordinator is None and "should be defined" in msg:
                    raise DistributedError(f"--distributed auto: no cluster environment found (SLURM, Open MPI, "
                                           f"a TPU pod): {msg}; pass --coordinator, --num-processes and "
                                           f"--process-id instead") from None
                if "RPC server" in msg:
                    msg += " (is the port in use by another program or run?)"
                raise DistributedError(f"could not join the coordinator {coordinator or '(auto-detected)'}: {msg}") from None
        group = Group(process_id=_d.global_state.process_id, num_processes=_d.global_state.num_processes,
                      timeout_s=timeout_s, _client=_d.global_state.client)
    try:
        check_devices(device)
    except DeviceError as e:
        group.abort(str(e))
        group.close()
        raise
    return group
