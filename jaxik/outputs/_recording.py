"""The recording output: ``recording.rrd`` of a finished run (:data:`RECORDING`).

It re-runs the worst trajectories with full histories under the representative fixed
base and relay (the report's choice, :func:`jaxik.stats.reference_pair`), the
worst-regret paths when the sweep has an oracle, and the seed's scenario, and logs them
with the sweep's overview and the report's findings (:mod:`jaxik.outputs._rerun_write`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path as FsPath

import jax
import numpy as np
import pandas as pd

from jaxik.batch._replay import replay_rows
from jaxik.core import _registry
from jaxik.engine._simulate import simulate
from jaxik.outputs._rerun_write import write_recording
from jaxik.outputs._scenario import paper_scenario
from jaxik.paths._draw import sample_paths
from jaxik.runs._outputs import Products
from jaxik.runs._sweep import Sweep
from jaxik.stats._select import reference_pair


def reference_settings(sweep: Sweep, summary: pd.DataFrame, family: str | None = None):
    """The ``(index, Settings)`` of the fixed base and the relay that the recording
    re-simulates: :func:`jaxik.stats.reference_pair` of the summary (the same choice as
    the report's); a missing method is the other's settings with that method."""
    fixed_row, relay_row = reference_pair(summary, family)
    built = sweep.build_settings()
    fi = None if fixed_row is None else int(fixed_row["setting"])
    ri = None if relay_row is None else int(relay_row["setting"])
    if fi is None and ri is None:  # no fixed and no relay setting (other methods only)
        f, r = dataclasses.replace(built[0], method="fixed"), dataclasses.replace(built[0], method="relay")
    else:
        f = built[fi] if fi is not None else dataclasses.replace(built[ri], method="fixed")
        r = built[ri] if ri is not None else dataclasses.replace(built[fi], method="relay")
    return (fi, f), (ri, r)


def worst_rows(runs: pd.DataFrame, setting: int | None, k: int) -> pd.DataFrame:
    """The report's criterion for "worst": not clean first, then the largest contour error."""
    rows = runs if setting is None else runs[runs["setting"] == setting]
    order = rows.assign(_ok=rows["clean"].astype(int)).sort_values(["_ok", "contour_max"], ascending=[True, False])
    return order.head(k)


# Issue 9: the worst-regret paths. These only choose rows and build the ``trajectories`` /
# ``pairs`` entries that write_recording logs with log_run.
def regret_rows(runs, relay_setting: int, k: int):
    """The ``k`` worst-regret paths: oracle-feasible, but the relay setting's run not clean.

    Worst first = the paths with the most margin the relay threw away, i.e. the least
    ``J_star`` (the best base motion kept every indicator lowest), per family. Empty
    when the runs table has no oracle rows.
    """
    if "feasible" not in runs or not (runs["method"] == "oracle").any() or k <= 0:
        return pd.DataFrame(columns=["family", "trajectory", "J_star"])
    orc = runs[runs["method"] == "oracle"]
    orc = orc[orc["setting"] == orc["setting"].min()]
    orc = orc[orc["feasible"].astype(float) == 1.0][["family", "trajectory", "J_star"]]
    rel = runs[(runs["setting"] == relay_setting) & ~runs["clean"].astype(bool)][["family", "trajectory"]]
    both = orc.merge(rel, on=["family", "trajectory"])
    return both.sort_values(["J_star", "family", "trajectory"]).head(k).reset_index(drop=True)


def regret_entries(rows, relay, oracle_settings, replay, others=()):
    """``(trajectories, pairs)`` for :func:`write_recording`: each regret path with the
    oracle's plan (``simulate`` of an ``oracle`` setting replays it through the shared
    step) beside the relay's motion, and beside it each of ``others`` (the first setting of a
    look-ahead method, e.g. the preview generator). ``replay(family, trajectory, settings) ->
    (Trajectory, Run)``."""
    trajs, pairs = [], []
    for rank, row in enumerate(rows.itertuples()):
        base = f"regret/{rank + 1}-{row.family}-{row.trajectory}"
        for st in (oracle_settings, relay, *others):
            name = st.method
            traj, run = replay(row.family, int(row.trajectory), st)
            label = f"{row.family} #{row.trajectory} ({name}), regret rank {rank + 1}, J* = {row.J_star:.3f}"
            trajs.append((f"{base}/{name}", run, traj, st.arm, float(np.asarray(st.gen.J_th)), label, name))
        pairs.append((f"{base}/oracle", f"{base}/relay",
                      f"regret {rank + 1}: {row.family} #{row.trajectory}, feasible (J* = {row.J_star:.3f}), relay not clean"))
        pairs += [(f"{base}/relay", f"{base}/{st.method}", f"regret {rank + 1}: {row.family} #{row.trajectory}, "
                   f"relay beside {st.method}") for st in others]
    return trajs, pairs


def drive_limits(st) -> dict:
    """The drive limits of a setting, as rows of a run's summary document in the recording."""
    omega = np.ravel(np.asarray(st.drive.omega_max, np.float64))
    return {"drive limit ω_max, rad/s (q1..q6)": " ".join(f"{w:g}" for w in np.broadcast_to(omega, 6)),
            "drive limit v7_max, m/s": f"{float(np.asarray(st.drive.v7_max)):g}"}


def replay_entries(sweep: Sweep, family: str, trajectories, settings, prefixes, labels):
    """Rows ``(trajectories[i], settings[i])`` of ``family`` re-run with full histories in the
    sweep's dtype (:func:`jaxik.batch._replay.replay_rows`: each row's own duration through
    :func:`jaxik.simulate`, so each run's metrics are the row's): ``(entries, replays)``, the entries for
    :func:`jaxik.rerun_log.write_recording` and the :class:`jaxik.batch._replay.Replay` of each."""
    fam = next(f for f in sweep.families if f.name == family)
    reps = replay_rows(fam, sweep.seed, list(trajectories), list(settings), steps=sweep.steps, dt=sweep.dt,
                       dtype=sweep.dtype, hold=sweep.hold)
    entries = [dict(prefix=p, run=r.run, traj=r.traj, arm=st.arm, J_th=float(np.asarray(st.gen.J_th)), label=lab,
                    method=st.method, limits=drive_limits(st))
               for p, r, st, lab in zip(prefixes, reps, settings, labels)]
    return entries, reps


def record(out: FsPath, sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame, findings_md: str | None,
           paper_runs=None, replays=None) -> FsPath:
    """Re-run the worst trajectories (fixed base and relay, :func:`recording_replays`, unless
    given as ``replays``) and take the seed's scenario, and write recording.rrd."""
    trajs, pairs = recording_replays(sweep, runs, summary) if replays is None else replays
    trajs, pairs = list(trajs), list(pairs)
    (_, fixed), (_, relay) = reference_settings(sweep, summary)
    if paper_runs is not None:
        (traj, fr, rr_), arm, J_th = paper_runs
        trajs.append(dict(prefix="seed/fixed", run=fr, traj=traj, arm=arm, J_th=J_th, method="fixed",
                          label="seed's scenario, fixed base (fig. 6)", limits=drive_limits(fixed)))
        trajs.append(dict(prefix="seed/relay", run=rr_, traj=traj, arm=arm, J_th=J_th, method="relay",
                          label="seed's scenario, relay generator (fig. 8)", limits=drive_limits(relay)))
        pairs.insert(0, ("seed/fixed", "seed/relay", "seed's scenario: fixed vs relay (figs. 6 and 8)"))
    return write_recording(out / "recording.rrd", summary=summary, runs=runs, trajectories=trajs,
                           findings_md=findings_md, pairs=pairs, recording_name=f"jaxik sweep {sweep.name}")


def recording_replays(sweep: Sweep, runs: pd.DataFrame, summary: pd.DataFrame) -> tuple[list, list]:
    """The recording's re-runs with full histories: the worst trajectories under the
    fixed base and the relay (:func:`replay_entries`) and, with an oracle, the
    worst-regret paths. Returns ``(entries, pairs)`` for :func:`record`."""
    (_, fixed), (relay_i, relay) = reference_settings(sweep, summary)
    trajs = []
    pairs = []
    worst = worst_rows(runs, relay_i, sweep.worst).reset_index(drop=True)
    base = [f"worst/{k + 1}-{row.family}-{row.trajectory}" for k, row in enumerate(worst.itertuples())]
    by_prefix = {}
    for family, rows in worst.groupby("family", sort=False):  # one replay call per family
        ids, b = rows["trajectory"].tolist(), [base[k] for k in rows.index]
        entries, _ = replay_entries(
            sweep, family, ids * 2, [fixed] * len(ids) + [relay] * len(ids),
            [f"{x}/{m}" for m in ("fixed", "relay") for x in b],
            [f"{family} #{i} ({m}), worst rank {k + 1}" for m in ("fixed", "relay") for k, i in zip(rows.index, ids)])
        by_prefix.update((e["prefix"], e) for e in entries)
    for k, (row, b) in enumerate(zip(worst.itertuples(), base)):
        trajs += [by_prefix[f"{b}/fixed"], by_prefix[f"{b}/relay"]]
        pairs.append((f"{b}/fixed", f"{b}/relay", f"worst {k + 1}: {row.family} #{row.trajectory}"))
    # Issue 9: the worst-regret paths (oracle-feasible, relay not clean), oracle plan beside relay.
    oracles = [s for s in sweep.build_settings() if s.method == "oracle"]
    if oracles:
        def replay(family, i, st):
            fam = next(f for f in sweep.families if f.name == family)
            if st.method != "oracle":  # the row's own duration, as every replayed row
                r = replay_rows(fam, sweep.seed, [i], [st], steps=sweep.steps, dt=sweep.dt, dtype=sweep.dtype,
                                hold=sweep.hold)[0]
                return r.traj, r.run
            with jax.enable_x64(sweep.dtype == "float64"):  # a whole-path solver covers all steps
                traj = sample_paths(fam, sweep.seed, [i], sweep.steps, sweep.dt,
                                    speed=float(np.asarray(st.tool_speed)), dtype=sweep.dtype)[0]
                return traj, simulate(traj, st)

        built = sweep.build_settings()
        ahead = [s for s in built if _registry.get(s.method).lookahead is not None][:1]
        extra, extra_pairs = regret_entries(regret_rows(runs, relay_i, sweep.worst), relay, oracles[0], replay, ahead)
        trajs += extra
        pairs += extra_pairs
    return trajs, pairs


class Recording:
    """The output that writes ``recording.rrd`` (:class:`jaxik.runs._outputs.Output`).

    It starts the seed's scenario and its replays in the run's background thread, so they
    compute while an output before it (the report) is drawn, and logs the findings an
    earlier output left in ``products.shared["findings_md"]``."""

    name = "recording"
    files = ("recording.rrd",)
    stage = "recording.rrd"

    def start(self, products: Products) -> None:
        start_scenario(products)
        products.background("replays", recording_replays, products.sweep, products.runs, products.summary)

    def write(self, products: Products) -> dict:
        scenario = products.result("paper_scenario") if products.paper else None
        replays = products.result("replays")
        rrd = record(products.out, products.sweep, products.runs, products.summary,
                     products.shared.get("findings_md"), paper_runs=scenario, replays=replays)
        return {"stats": {"recording_bytes": rrd.stat().st_size}}


def start_scenario(products: Products) -> None:
    """The seed's scenario in the background, once per run, for every output that shows it."""
    if products.paper:
        sweep = products.sweep
        products.background("paper_scenario", paper_scenario, products.summary, dt=sweep.dt, dtype=sweep.dtype,
                            steps=sweep.steps)


RECORDING = Recording()
