#!/usr/bin/env python
"""Writes the two mission paths of sweeps/mission.toml (docs/paths.md): run it to regenerate them.

    python sweeps/paths/make_paths.py        # writes hull_lawnmower.csv and pipe_follow.csv here

Both are what a mission planner would hand over: rows of ``t, x, y, z, ax, ay, az, bx, by,
bz`` in the seed's frame Oxyz (z down; the seed's arm, shoulder at (0, 0, 0.4) m), written
with :func:`jaxik.write_path`.

- ``hull_lawnmower.csv``: a hull inspection. The hull is the vertical plane y = 1 m in front
  of the vehicle; the tool faces it (a* = [0 1 0], b* = [0 0 1]) and sweeps three rows along
  x from 0.1 to 1.6 m at depths z = 0.85, 1.0, 1.15 m, joined by half circles, at 0.2 m/s,
  sampled at 10 Hz (the sweep's dt resamples it). Beyond x ≈ 0.8–1.0 m the fixed base cannot
  reach the rows: the base has to follow the tool out and back, once per row.
- ``pipe_follow.csv``: a pipe inspection. The pipe's axis runs from x = 0.15 to 1.75 m,
  sloping from z = 0.6 to 0.85 m with an S-bend of ±6 cm in y about y = 1.15 m; the tool
  stands 10 cm off the axis, pointing at it, and weaves ±0.35 rad about the pipe (a turn of
  a* and b* about the axis' tangent, a period every 0.6 m). One row every 1 cm of arc, at
  0.2 m/s, slowing to 0.12 m/s through the bend: the times are not uniform.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))  # this checkout's jaxik, wherever the script runs from

import jaxik  # noqa: E402


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def hull_lawnmower(speed=0.2, rate=10.0, x0=0.1, x1=1.6, y=1.0, depths=(0.85, 1.0, 1.15)):
    """Rows along x joined by half circles in the plane y = ``y``, sampled every 1/rate s."""
    radius = (depths[1] - depths[0]) / 2
    pieces = []  # (length, point at arc length u of the piece)
    for k, z in enumerate(depths):
        a, b = (x0, x1) if k % 2 == 0 else (x1, x0)
        pieces.append((abs(b - a), lambda u, a=a, b=b, z=z: np.stack(
            [a + np.sign(b - a) * u, np.full_like(u, y), np.full_like(u, z)], -1)))
        if k + 1 < len(depths):
            side = 1.0 if k % 2 == 0 else -1.0  # the turn bulges beyond the row's end
            cx, cz = b, z + radius
            pieces.append((np.pi * radius, lambda u, cx=cx, cz=cz, side=side: np.stack(
                [cx + side * radius * np.sin(u / radius), np.full_like(u, y), cz - radius * np.cos(u / radius)], -1)))
    total = sum(length for length, _ in pieces)
    t = np.arange(int(np.floor(total / speed * rate)) + 1) / rate
    s = speed * t
    r = np.empty((len(t), 3))
    start = 0.0
    for length, point in pieces:
        here = (s >= start) & (s <= start + length + 1e-12)
        r[here] = point(s[here] - start)
        start += length
    a = np.tile([0.0, 1.0, 0.0], (len(t), 1))
    b = np.tile([0.0, 0.0, 1.0], (len(t), 1))
    return jaxik.Trajectory(t=t, r=r, a=a, b=b)


def pipe_follow(x0=0.15, x1=1.75, standoff=0.1, weave=0.35, period=0.6, fast=0.2, slow=0.12, step=0.01):
    """The tool around a sloping S-bent pipe, weaving about it; non-uniform times."""
    xs = np.linspace(x0, x1, 4001)
    axis = np.stack([xs, 1.15 + 0.06 * np.sin(2 * np.pi * (xs - x0) / (x1 - x0)),
                     0.6 + 0.25 * ((xs - x0) / (x1 - x0)) ** 2], -1)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(axis, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1], step)
    c = np.stack([np.interp(s, arc, axis[:, j]) for j in range(3)], -1)
    tangent = _unit(np.gradient(c, s, axis=0))
    # The frame at rest: a* towards +y (at the pipe), made orthogonal to the tangent; b* = t × a*.
    a0 = _unit(np.array([0.0, 1.0, 0.0]) - (tangent @ np.array([0.0, 1.0, 0.0]))[:, None] * tangent)
    b0 = np.cross(tangent, a0)
    theta = weave * np.sin(2 * np.pi * s / period)
    a = np.cos(theta)[:, None] * a0 + np.sin(theta)[:, None] * b0
    b = -np.sin(theta)[:, None] * a0 + np.cos(theta)[:, None] * b0
    r = c - standoff * a
    bend = np.exp(-(((s / s[-1]) - 0.5) / 0.15) ** 2)  # slower through the middle of the bend
    v = fast - (fast - slow) * bend
    ds = np.linalg.norm(np.diff(r, axis=0), axis=1)
    t = np.concatenate([[0.0], np.cumsum(ds / (0.5 * (v[1:] + v[:-1])))])
    return t, r, a, b


def main():
    hull = hull_lawnmower()
    jaxik.write_path(hull, HERE / "hull_lawnmower.csv")
    t, r, a, b = pipe_follow()
    # Not uniform in time, so not a Trajectory: the same ten columns written directly.
    cols = np.column_stack([t, r, a, b])
    lines = [",".join(jaxik.paths.COLUMNS)] + [",".join(repr(float(x)) for x in row) for row in cols]
    (HERE / "pipe_follow.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    for name in ("hull_lawnmower.csv", "pipe_follow.csv"):
        tr = jaxik.read_path(HERE / name, dt=0.01)
        print(f"{name}: {len(jaxik.paths._pathfile.load_path_file(HERE / name).t)} rows, "
              f"{float(tr.t[-1] - tr.t[0]):.2f} s, {float(tr.s[-1]):.2f} m")


if __name__ == "__main__":
    main()
