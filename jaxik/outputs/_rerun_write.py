"""Rerun recordings of runs and sweeps (``recording.rrd``; open with ``rerun recording.rrd``).

:func:`write_recording` writes the whole file: the blueprint (:mod:`jaxik.outputs._rerun_layout`),
the sweep's overview and findings (:mod:`jaxik.outputs._rerun_overview`) and each run
(:mod:`jaxik.outputs._rerun_run`, where the entity paths of a run are listed). Nothing
here spawns a viewer or opens a network connection: it streams to a file sink only.
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path

import rerun as rr

from jaxik.core._params import GeneratorParams
from jaxik.outputs._rerun_layout import blueprint
from jaxik.outputs._rerun_overview import axis_note, log_findings, log_overview
from jaxik.outputs._rerun_run import _check_run, generator_signals, log_run

_RUN_KEYS = ("prefix", "run", "traj", "arm", "J_th", "label", "method", "limits")


def _as_run_spec(item) -> dict:
    if isinstance(item, Mapping):
        spec = dict(item)
    else:
        spec = dict(zip(_RUN_KEYS, item))
    missing = [k for k in ("prefix", "run", "traj") if k not in spec]
    if missing:
        raise ValueError(f"a trajectory entry needs {', '.join(missing)}; got keys {sorted(spec)}")
    spec.setdefault("arm", None)
    spec.setdefault("J_th", GeneratorParams.J_th)
    spec.setdefault("label", "")
    spec.setdefault("method", None)
    spec.setdefault("limits", None)
    unknown = set(spec) - set(_RUN_KEYS)
    if unknown:
        raise ValueError(f"a trajectory entry has unknown keys {sorted(unknown)}; known: {list(_RUN_KEYS)}")
    return spec


def write_recording(
    path,
    *,
    summary=None,
    runs=None,
    trajectories: Sequence = (),
    findings_md: str | None = None,
    pairs: Sequence[tuple] = (),
    application_id: str = "jaxik",
    recording_name: str | None = None,
) -> Path:
    """Write a complete ``.rrd`` file: overview, runs, findings and the blueprint.

    Args:
        path: the ``.rrd`` file to write (its folder must exist; an existing file is replaced).
        summary, runs: the summary and runs tables for :func:`log_overview` (optional).
        trajectories: entries ``(prefix, run, traj, arm, J_th, label, method, limits)`` as
            tuples (all after ``traj`` optional) or dicts with those keys, each logged with
            :func:`log_run`.
        findings_md: the report's findings (markdown), or None.
        pairs: prefixes shown side by side, see :func:`blueprint`.
        application_id: the Rerun application id (blueprints are kept per id).
        recording_name: the recording's name in the viewer (default: the file's stem).

    Returns:
        ``path`` as a :class:`pathlib.Path`. Open it with ``rerun <path>``.
    """
    path = Path(path)
    specs = [_as_run_spec(x) for x in trajectories]
    prefixes = [s["prefix"].strip("/") for s in specs]
    if len(set(prefixes)) != len(prefixes):
        raise ValueError(f"trajectory prefixes must be unique, got {prefixes}")
    for s in specs:  # fail before the file is opened
        _check_run(s["run"], s["traj"])
    known = set(prefixes)
    for pair in pairs:
        bad = [p for p in pair[:2] if p.strip("/") not in known]
        if bad:
            raise ValueError(f"pair {pair!r} names prefixes that were not logged: {bad}")
    bp = blueprint(
        prefixes, names={s["prefix"].strip("/"): s["label"] or s["prefix"].strip("/") for s in specs},
        pairs=[(a.strip("/"), b.strip("/"), *rest) for a, b, *rest in pairs],
        overview=summary is not None or runs is not None, findings=findings_md is not None,
        axis=axis_note(summary) if summary is not None and len(summary) else "",
        generators=[s["prefix"] for s in specs if generator_signals(s["run"], s["method"])],
    )
    if path.exists():
        path.unlink()
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.save(path)  # the file sink must exist before anything is logged
    try:
        rec.send_recording_name(recording_name or path.stem)
        rec.send_blueprint(bp)
        log_overview(rec, summary, runs)
        for s in specs:
            log_run(rec, s["prefix"], s["run"], s["traj"], s["arm"], s["J_th"], s["label"], s["method"], s["limits"])
        if findings_md is not None:
            log_findings(rec, findings_md)
        rec.flush()
    finally:
        rec.disconnect()  # closes the file sink and writes its footer
    if not path.exists():
        raise RuntimeError(f"Rerun wrote nothing to {path}: is logging disabled (RERUN=off)?")
    return path
