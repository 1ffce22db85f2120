"""Resuming a run folder: the sweep it holds and the checks that it is this sweep's.

``--resume DIR`` alone completes a run from the folder's own ``sweep.toml`` with the
run-level overrides its ``meta.json`` recorded (:func:`folder_sweep`); a sweep given beside
it must have the same fingerprint, and a refusal names the key that differs.
"""

from __future__ import annotations

import json
from pathlib import Path as FsPath

from jaxik.core._run_keys import OVERRIDE_KEYS
from jaxik.runs._folder import PARTS, check_reuse, is_jaxik_folder
from jaxik.runs._sweep import Sweep, SweepError, load_sweep


class RunError(RuntimeError):
    """A run that cannot proceed (bad output folder, mismatched resume...); exit code 2."""


def folder_sweep(out: FsPath, overrides: dict | None = None) -> Sweep:
    """The sweep a run folder holds: its ``sweep.toml`` with the run-level overrides its
    ``meta.json`` recorded (a copied or moved folder resumes from itself alone). A folder
    that is missing, foreign or holds a link is refused first, as ``--resume`` refuses it
    (:func:`jaxik.runs._folder.check_reuse`)."""
    check_reuse(out, resume=True)
    try:
        recorded = json.loads((out / "meta.json").read_text())
    except (OSError, ValueError):
        recorded = {}
    recorded = recorded if isinstance(recorded, dict) else {}
    given = {k: recorded.get(k) for k in OVERRIDE_KEYS} | {k: v for k, v in (overrides or {}).items() if v is not None}
    if not (out / "sweep.toml").exists() and not (out / "sweep.toml").is_symlink():
        raise RunError(f"--resume {out}: no sweep.toml, not a complete jaxik run folder{_start_again(out)}; "
                       "nothing was changed")
    return load_sweep(out / "sweep.toml", given)


def _start_again(out: FsPath) -> str:
    """The next step for a jaxik folder that cannot be resumed (a run that died before it
    wrote its sweep.toml and meta.json): start it again in place."""
    if is_jaxik_folder(out):
        return (f"; the run never started computing: start it again with --out {out} --force")
    return ""


def _difference(out: FsPath, sweep: Sweep) -> str:
    """Which run-level value, family or setting differs between the folder's sweep and ``sweep``."""
    try:
        theirs = folder_sweep(out)
    except (SweepError, RunError, ValueError, OSError):  # a folder that says nothing more
        return ""
    for f in ("seed", "trajectories", "dt", "steps", "dtype", "chunk_size", "hold", "families", "settings", "counts"):
        a, b = getattr(theirs, f), getattr(sweep, f)
        if a != b:
            if f == "settings" and len(a) == len(b):
                i = next(i for i, (x, y) in enumerate(zip(a, b)) if x != y)
                k = next(k for k in sorted(set(a[i]) | set(b[i])) if a[i].get(k) != b[i].get(k))
                return f"; setting {i} differs in {k}: {a[i].get(k)!r} in the folder, {b[i].get(k)!r} here"
            if f == "counts":  # the groups' trajectories
                a, b, f = theirs.setting_counts(), sweep.setting_counts(), "the settings' trajectories"
            shown = (lambda v: f"{len(v)} settings") if f == "settings" else repr
            return f"; {f} differs: {shown(a)} in the folder, {shown(b)} here"
    return ""


def check_resume_folder(out: FsPath, sweep: Sweep) -> None:
    """That ``out`` holds this sweep's ``meta.json`` and a ``parts/`` folder (``RunError``)."""
    meta = out / "meta.json"
    try:
        recorded = json.loads(meta.read_text())
    except FileNotFoundError:
        raise RunError(f"--resume {out}: no meta.json, not a complete jaxik run folder{_start_again(out)}; "
                       "nothing was changed") from None
    except (OSError, ValueError) as e:
        why = e.strerror if isinstance(e, OSError) else f"not valid JSON ({str(e).splitlines()[0]})"
        raise RunError(f"--resume {out}: meta.json cannot be read: {why}; nothing was changed") from None
    fp = recorded.get("fingerprint") if isinstance(recorded, dict) else None
    if not isinstance(fp, str):
        raise RunError(f"--resume {out}: meta.json holds no sweep fingerprint (not written by jaxik, or damaged); "
                       "nothing was changed")
    if fp != sweep.fingerprint():
        raise RunError(f"--resume {out}: the folder was written by a different sweep (fingerprint {fp}, this sweep "
                       f"{sweep.fingerprint()}{_difference(out, sweep)}): {out / 'sweep.toml'} is not {sweep.path}; "
                       f"pass --resume {out} alone to complete it from its own sweep.toml; nothing was changed")
    if not (out / PARTS).is_dir():
        raise RunError(f"--resume {out}: no {PARTS}/ folder, so there is nothing to resume; start a new run with "
                       f"--out (or --out {out} --force); nothing was changed")
