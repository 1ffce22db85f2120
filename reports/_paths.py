"""The report's "paths" section (issue 12 item 2): a few paths of each family drawn in
the x–z plane, and each family's workspace measured on a sample of its paths (the
quantities of docs/method.md, "Workspace, measured").

The paths are regenerated from the sweep's own family parameters (``sweep.toml`` in the
folder, else the family's defaults by name) and seed, so path ``i`` here is row ``i``'s.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pandas as pd
from matplotlib.figure import Figure

import jaxik

from ._figures import FigureOut, _png

# Paths drawn per family and paths measured per family, each sampled at POINTS times
# over the sweep's duration (a fixed sample: the same numbers every build). The paths are
# the sweep's own, sampled coarser than its dt: drawing and measuring them costs well
# under a second, where sampling at the sweep's 3001 steps cost seconds.
DRAWN = 8
MEASURED = 64
POINTS = 301


# The product's IK, not the tests' NumPy cross-check (jaxik.testing.ik): on the 3 x 64 x 301
# samples of sweeps/methods.toml's families the masks are equal point for point, and the
# call costs ~0.2 ms per family after one ~0.2 s compile (NumPy: ~9 ms per family).
@jax.jit
def _reachable(r, a, b, arm):
    """Whether the fixed base (q7 = 0) reaches each sample of a batch of paths (``r``, ``a``,
    ``b``: ``(paths, points, 3)``): the product's IK (``jaxik.ik``), vmapped over paths and
    points, in the samples' dtype."""
    return jax.vmap(jax.vmap(lambda r, a, b: jaxik.ik(r, a, b, 0.0, arm)[1]))(r, a, b)


def _families(out_dir: Path, names) -> dict:
    """The sweep's family objects by name (from the folder's ``sweep.toml``, else by name)."""
    fams = {}
    src = out_dir / "sweep.toml"
    if src.is_file():
        try:
            fams = {f.name: f for f in jaxik.load_sweep(src).families}
        except Exception:  # noqa: BLE001 - a folder's old sweep file must not lose the report
            fams = {}
    for n in names:
        if n not in fams:
            try:
                fams[n] = jaxik.paths.family_from_name(n)
            except ValueError:
                pass
    return fams


def _run_facts(out_dir: Path, runs: pd.DataFrame) -> dict:
    meta = {}
    try:
        meta = json.loads((out_dir / "meta.json").read_text())
    except (OSError, ValueError):
        pass
    seed = int(runs["seed"].iloc[0]) if "seed" in runs.columns else int(meta.get("seed", 0))
    dt = float(meta.get("dt", 0.01))
    steps = int(meta.get("steps", 3001))
    speed = float(runs["tool_speed"].iloc[0]) if "tool_speed" in runs.columns else 0.3
    return {"seed": seed, "dt": dt, "steps": steps, "speed": speed}


def _sample(fam, seed: int, ids, dt: float, speed: float):
    """``jaxik.sample_paths`` of ``ids`` at POINTS steps, in float32: the paths are drawn
    on the same compiled program as the recording's replays (``jaxik.paths.sample_family``)."""
    return jaxik.sample_paths(fam, seed, np.asarray(ids), POINTS, dt, speed=speed, dtype="float32")


def _planned(fam, seed: int, dt: float, speed: float):
    """A ``file`` family's own paths, unperturbed (one per file), else None: what its
    perturbed copies are drawn around."""
    if not isinstance(fam, jaxik.paths.File):
        return None
    plain = jaxik.paths.File(path=fam.path)  # every range at its default: each file's own path
    return _sample(plain, seed, np.arange(len(fam.names)), dt, speed), fam.names


def paths_section(out_dir: Path, runs: pd.DataFrame):
    """``(figure or None, table header, table rows, notes)`` of the paths section."""
    names = list(dict.fromkeys(runs["family"]))
    fams = _families(out_dir, names)
    facts = _run_facts(out_dir, runs)
    notes = [f"{n}: family unknown to this jaxik, so no paths drawn." for n in names if n not in fams]
    names = [n for n in names if n in fams]
    if not names:
        return None, [], [], notes
    arm = jaxik.Settings().arm
    duration = (facts["steps"] - 1) * facts["dt"]
    fig = Figure(figsize=(4.2 * len(names), 3.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(names), squeeze=False)).ravel()
    header = ["family", "paths measured", "length (m) p5 / p50 / p95", "path time (s) p50", "y (m) min / max",
              "share inside the fixed base's reach, mean"]
    rows = []
    for ax, name in zip(axes, names):
        n_traj = int(runs.loc[runs["family"] == name, "trajectory"].max()) + 1 if "trajectory" in runs else MEASURED
        ids = np.arange(min(MEASURED, max(n_traj, 1)))
        tr = _sample(fams[name], facts["seed"], ids, duration / (POINTS - 1), facts["speed"])
        r, s = np.asarray(tr.r, float), np.asarray(tr.s, float)
        t = np.asarray(tr.t, float)
        planned = _planned(fams[name], facts["seed"], duration / (POINTS - 1), facts["speed"])
        if planned is not None:  # the files' own paths under their perturbed copies
            for j, file in enumerate(planned[1]):
                ax.plot(planned[0].r[j, :, 0], planned[0].r[j, :, 2], color="k", linewidth=2.2, alpha=0.35,
                        label=f"{file} (as planned)")
        for i in range(min(DRAWN, len(ids))):
            ax.plot(r[i, :, 0], r[i, :, 2], linewidth=1.0, label=f"#{int(ids[i])}" if i < 4 else None)
            ax.plot(r[i, 0, 0], r[i, 0, 2], "o", color="k", markersize=2.5)
        if planned is not None:
            ax.legend(fontsize=6, loc="best")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("z (m)", fontsize=8)
        ax.set_title(f"{name}: paths #0–#{min(DRAWN, len(ids)) - 1} (dot: start)", fontsize=8)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        length = s[:, -1]
        ptime = np.array([t[i, np.argmax(s[i] >= s[i, -1] - 1e-9)] for i in range(len(ids))])
        # The share of each path's time inside the reach, up to its path time (not the hold after).
        ok = np.asarray(_reachable(tr.r, tr.a, tr.b, arm))
        moving = t <= ptime[:, None]
        reach = (ok & moving).sum(axis=1) / moving.sum(axis=1)
        p5, p50, p95 = np.percentile(length, [5, 50, 95])
        rows.append([name, str(len(ids)), f"{p5:.2f} / {p50:.2f} / {p95:.2f}", f"{np.median(ptime):.1f}",
                     f"{r[:, :, 1].min():.2f} / {r[:, :, 1].max():.2f}", f"{100 * reach.mean():.0f} %"])
    fig.suptitle("Sample paths in the x–z plane (the base moves along x)", fontsize=9)
    files = [fams[n] for n in names if isinstance(fams[n], jaxik.paths.File)]
    note = (f" A file family's paths are its files' own ({', '.join(files[0].names)}; grey, as planned) and "
            "their perturbed copies (offset, time scale, yaw drawn per trajectory), at the files' own timing."
            if files else "")
    out = FigureOut("paths", "Sample paths", f"The first {DRAWN} paths of each family, as the sweep drew them "
                    f"(seed {facts['seed']}, tool speed {facts['speed']:g} m/s).{note}", _png(fig))
    return out, header, rows, notes
