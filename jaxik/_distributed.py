"""Several processes (hosts) sharing one sweep through JAX's own multi-process runtime.

``jax.distributed.initialize`` connects the processes to a coordinator (process 0);
its key-value store carries the handshake: every process checks that it runs the same
sweep (a fingerprint of the sweep and options) once process 0 has prepared the output
folder, and process 0 waits for every process to report its chunks done before it
merges. The work itself needs no collectives: each process computes a disjoint,
deterministic share of the chunks on its local devices and writes its own part files.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


class DistributedError(RuntimeError):
    """A multi-process run that cannot proceed (coordinator, ids, mismatched sweeps)."""


@dataclass
class Group:
    process_id: int = 0
    num_processes: int = 1
    timeout_s: int = 60
    _client: object | None = None

    def _set(self, key: str, value: str) -> None:
        if self._client is not None:
            self._client.key_value_set(key, value)

    def _get(self, key: str, timeout_s: float | None) -> str:
        ms = int(1000 * (timeout_s if timeout_s is not None else 7 * 24 * 3600))
        return self._client.blocking_key_value_get(key, ms)

    def agree(self, fingerprint: str, out) -> None:
        """Process 0 publishes the sweep's fingerprint once the folder is ready; the
        others compare theirs and report; process 0 stops if any differs."""
        if self.num_processes == 1:
            return
        if self.process_id == 0:
            self._set("jaxik/fingerprint", fingerprint)
            bad = []
            for p in range(1, self.num_processes):
                status = self._wait(f"jaxik/status/{p}", self.timeout_s, what=f"process {p} to check in")
                if status != "ok":
                    bad.append(f"process {p}: {status}")
            self._set("jaxik/go", "stop" if bad else "go")
            if bad:
                raise DistributedError("mismatched sweeps between processes: " + "; ".join(bad) + "; nothing was computed")
        else:
            theirs = self._wait("jaxik/fingerprint", self.timeout_s, what="process 0 to prepare the output folder")
            mine_ok = theirs == fingerprint
            self._set(f"jaxik/status/{self.process_id}",
                      "ok" if mine_ok else f"sweep fingerprint {fingerprint} differs from process 0's {theirs}")
            go = self._wait("jaxik/go", self.timeout_s, what="process 0's go")
            if not mine_ok:
                raise DistributedError(f"this process's sweep (fingerprint {fingerprint}) differs from process 0's "
                                       f"({theirs}): every process must run the same sweep file and options")
            if go != "go":
                raise DistributedError("process 0 stopped the run: another process runs a different sweep")

    def done(self) -> None:
        if self.num_processes > 1:
            self._set(f"jaxik/done/{self.process_id}", "done")

    def wait_all(self, timeout_s: float | None = None) -> None:
        for p in range(1, self.num_processes):
            self._wait(f"jaxik/done/{p}", timeout_s, what=f"process {p} to finish its chunks")

    def _wait(self, key: str, timeout_s, what: str) -> str:
        try:
            return self._get(key, timeout_s)
        except Exception as e:  # noqa: BLE001 - the runtime raises its own error types
            raise DistributedError(f"gave up waiting for {what} ({type(e).__name__}: {str(e).splitlines()[0][:200]})") from None

    def close(self) -> None:
        if self._client is not None:
            import jax

            try:
                jax.distributed.shutdown()
            except Exception:  # noqa: BLE001 - shutting down after a failure must not mask it
                pass


def start(coordinator: str | None, num_processes: int | None, process_id: int | None, mode: str | None,
          timeout_s: int = 60) -> Group:
    """Join the multi-process runtime (or return a single-process group)."""
    if coordinator is None and mode is None:
        return Group()
    import jax
    from jax._src import distributed as _d

    t0 = time.perf_counter()
    try:
        if mode == "auto":
            jax.distributed.initialize(initialization_timeout=timeout_s)
        else:
            jax.distributed.initialize(coordinator_address=coordinator, num_processes=num_processes,
                                       process_id=process_id, initialization_timeout=timeout_s)
    except Exception as e:  # noqa: BLE001
        msg = str(e).splitlines()[0][:300] if str(e) else type(e).__name__
        raise DistributedError(f"could not join the coordinator {coordinator or '(auto-detected)'} within "
                               f"{timeout_s} s ({time.perf_counter() - t0:.0f} s): {msg}") from None
    return Group(process_id=jax.process_index(), num_processes=jax.process_count(), timeout_s=timeout_s,
                 _client=_d.global_state.client)
