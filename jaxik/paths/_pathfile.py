"""Users' own paths in files: :func:`read_path` and :func:`write_path` (CSV or Parquet).

The format (docs/paths.md): one row per sample, the columns ``t, x, y, z, ax, ay, az,
bx, by, bz`` — time (s), the tool point r* (m) and the unit vectors a*, b* in Oxyz, as
the seed writes them. Extra columns are ignored. Every check happens here, on the host,
before anything is compiled: a bad file is refused with one line (:class:`PathFileError`)
naming the file, the row (the data row, 1 = the first after the header) and the column.

Numbers are parsed from their text with NumPy's correctly rounded conversion (not the
CSV parser's own, which in pandas < 3 may be one ulp off), and :func:`write_path` writes
the shortest text that reads back to the same float64, so a float64 round trip is exact.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import stat
import warnings
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np
import pandas as pd

from jaxik.core._host import available_memory
from jaxik.core._trajectory import UNIT_TOL, Trajectory

COLUMNS = ("t", "x", "y", "z", "ax", "ay", "az", "bx", "by", "bz")
FORMATS = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet"}
# Reading a CSV holds its text, each cell as a string and then the numbers: about ten
# times the file's size at the peak; a Parquet table about four times its decoded size.
CSV_MEMORY_FACTOR = 10
PARQUET_MEMORY_FACTOR = 4


class PathFileError(ValueError):
    """A path file that cannot be used; the one-line message names the file, the row and the column."""


@dataclass(frozen=True, eq=False)
class PathFile:
    """One checked path file, as read: float64 host arrays and the file's bytes.

    ``t`` (n,), ``r``, ``a``, ``b`` (n, 3): the file's rows (n >= 2, ``t`` strictly
    increasing, ``a`` and ``b`` unit and orthogonal within :data:`UNIT_TOL`); ``raw``: the
    bytes read (a run folder keeps this copy); ``digest``: a hash of the numbers."""

    file: str
    t: np.ndarray
    r: np.ndarray
    a: np.ndarray
    b: np.ndarray
    raw: bytes

    @property
    def name(self) -> str:
        return FsPath(self.file).name

    @property
    def duration(self) -> float:
        """The path's own duration: the last row's time less the first's (s)."""
        return float(self.t[-1] - self.t[0])

    @property
    def digest(self) -> str:
        h = hashlib.sha256()
        for x in (self.t, self.r, self.a, self.b):
            h.update(np.ascontiguousarray(x, np.float64).tobytes())
        return h.hexdigest()


def arc_length(r: np.ndarray) -> np.ndarray:
    """The cumulative length of the polyline through ``r`` (n, 3), float64: a file's
    arc length, the same numbers for :func:`read_path` and the file family's table."""
    d = np.diff(np.asarray(r, np.float64), axis=0)
    seg = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
    return np.concatenate([[0.0], np.cumsum(seg)])


def _gb(n: float) -> str:
    return f"{n / 1e9:.3g} GB" if n >= 1e8 else f"{n / 1e6:.3g} MB" if n >= 1e5 else f"{int(n)} bytes"


def _check_memory(file: str, needed: float) -> None:
    avail = available_memory()
    if avail is not None and needed > avail:
        raise PathFileError(f"{file}: too large for memory: reading it needs about {_gb(needed)}, "
                            f"{_gb(avail)} available")


def _first_line(e: Exception) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__


def _read_bytes(file: str) -> bytes:
    try:
        mode = os.stat(file).st_mode
    except FileNotFoundError:
        raise PathFileError(f"{file}: no such path file") from None
    except OSError as e:
        raise PathFileError(f"{file}: cannot be read ({e.strerror or e})") from None
    if not stat.S_ISREG(mode):
        raise PathFileError(f"{file}: not a regular file (a folder, a pipe or a device), not a path file")
    factor = CSV_MEMORY_FACTOR if _format(file) == "csv" else 1  # a Parquet file's decoded size: its footer
    _check_memory(file, factor * os.stat(file).st_size)
    try:
        with open(file, "rb") as f:
            return f.read()
    except OSError as e:
        raise PathFileError(f"{file}: cannot be read ({e.strerror or e})") from None


def _format(file: str) -> str:
    suffix = FsPath(file).suffix.lower()
    if suffix not in FORMATS:
        raise PathFileError(f"{file}: unknown path file format {suffix or '(no suffix)'!r}: the name must end in "
                            f"{', '.join(FORMATS)}")
    return FORMATS[suffix]


def _numbers(file: str, col: str, values) -> np.ndarray:
    """A column's cells as float64 (correctly rounded from their text); a cell that is no
    number is refused naming its row."""
    text = np.array([str(v) for v in values]) if len(values) else np.zeros(0, str)
    try:
        return text.astype(np.float64)
    except ValueError:
        pass
    for i, v in enumerate(text):
        try:
            float(v)
        except ValueError:
            shown = "an empty cell" if v.strip() == "" else f"{v[:40]!r}"
            raise PathFileError(f"{file}: row {i + 1}, column {col!r}: {shown} is not a number") from None
    raise PathFileError(f"{file}: column {col!r}: not numbers")  # NumPy refused what float() reads


def _columns_of(file: str, found) -> dict[str, str]:
    """The format's columns among the file's ``found`` header names (stripped of spaces)."""
    names = {}
    for c in found:
        key = str(c).strip()
        if key in COLUMNS and key not in names:
            names[key] = c
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        shown = ", ".join(str(c).strip() for c in list(found)[:12]) or "none"
        raise PathFileError(f"{file}: column {missing[0]!r} missing (header row: {shown}); a path file has the "
                            f"columns {', '.join(COLUMNS)}")
    return names


def _parse_csv(file: str, raw: bytes) -> dict[str, np.ndarray]:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise PathFileError(f"{file}: not UTF-8 text: byte {raw[e.start]:#04x} at line {line} "
                            f"(offset {e.start})") from None
    if text.startswith("\ufeff"):  # a byte-order mark some spreadsheets write
        text = text[1:]
    try:
        with warnings.catch_warnings():  # a trailing comma on every row: an empty last field, not data
            warnings.simplefilter("ignore", pd.errors.ParserWarning)
            # Every cell as text (converted below); index_col=False: a row with more cells than
            # the header is refused, never read as an index.
            df = pd.read_csv(io.StringIO(text), dtype=str, na_filter=False, index_col=False)
    except (ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as e:
        raise PathFileError(f"{file}: not a CSV table ({_first_line(e)})") from None
    names = _columns_of(file, df.columns)
    return {k: _numbers(file, k, df[c].to_numpy(dtype=object)) for k, c in names.items()}


def _parse_parquet(file: str, raw: bytes) -> dict[str, np.ndarray]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(io.BytesIO(raw))
        _check_memory(file, PARQUET_MEMORY_FACTOR * 8 * pf.metadata.num_rows * len(COLUMNS))
        names = _columns_of(file, pf.schema_arrow.names)
        table = pf.read(columns=list(names.values()))
    except PathFileError:
        raise
    except (OSError, ValueError, pa.ArrowException) as e:
        raise PathFileError(f"{file}: not a Parquet file ({_first_line(e)})") from None
    out = {}
    for k, c in names.items():
        col = table.column(c)
        if col.null_count:
            i = int(np.flatnonzero(np.asarray(col.is_null()))[0])
            raise PathFileError(f"{file}: row {i + 1}, column {k!r}: an empty cell (null) is not a number")
        if pa.types.is_integer(col.type) or pa.types.is_floating(col.type):
            out[k] = np.asarray(col.to_numpy(), dtype=np.float64)
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            out[k] = _numbers(file, k, col.to_pylist())
        else:
            raise PathFileError(f"{file}: row 1, column {k!r}: of type {col.type}, not numbers")
    return out


def _check(file: str, cols: dict[str, np.ndarray]) -> None:
    """The format's rules, each refused at its first row (1-based data row)."""
    n = len(cols["t"])
    if n < 2:
        raise PathFileError(f"{file}: {n} data row{'s' if n != 1 else ''}, column 't': a path needs at least 2 rows")
    for c in COLUMNS:
        bad = np.flatnonzero(~np.isfinite(cols[c]))
        if bad.size:
            i = int(bad[0])
            raise PathFileError(f"{file}: row {i + 1}, column {c!r}: {float(cols[c][i])!r} is not a finite number")
    t = cols["t"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise PathFileError(f"{file}: row {i + 1}, column 't': {float(t[i])!r} does not increase on the row before "
                            f"({float(t[i - 1])!r}); t must increase strictly")
    vec = {v: np.stack([cols[v + k] for k in "xyz"], 1) for v in "ab"}
    for v in "ab":
        norm = np.sqrt(np.sum(vec[v] ** 2, axis=1))
        bad = np.flatnonzero(np.abs(norm - 1) > UNIT_TOL)
        if bad.size:
            i = int(bad[0])
            raise PathFileError(f"{file}: row {i + 1}, columns '{v}x, {v}y, {v}z': |{v}| = {norm[i]:.9g}, not a unit "
                                f"vector (tolerance {UNIT_TOL:g})")
    dot = np.abs(np.sum(vec["a"] * vec["b"], axis=1))
    bad = np.flatnonzero(dot > UNIT_TOL)
    if bad.size:
        i = int(bad[0])
        raise PathFileError(f"{file}: row {i + 1}, columns 'ax..az' and 'bx..bz': a·b = {dot[i]:.9g}, a and b are "
                            f"not orthogonal (tolerance {UNIT_TOL:g})")


def load_path_file(file) -> PathFile:
    """Read and check one path file (:class:`PathFileError` naming the file, the row and the column)."""
    file = os.fspath(file)
    fmt = _format(file)
    raw = _read_bytes(file)
    cols = _parse_csv(file, raw) if fmt == "csv" else _parse_parquet(file, raw)
    _check(file, cols)
    xyz = lambda v: np.stack([cols[v + k] for k in "xyz"], 1)  # noqa: E731
    return PathFile(file=file, t=cols["t"], r=np.stack([cols[k] for k in "xyz"], 1), a=xyz("a"), b=xyz("b"),
                    raw=raw)


# ---------------------------------------------------------------- resampling (host, float64)
# A run's time lands on a file's row when it is within SNAP of that row's interval: the
# row's own numbers are used, not an interpolation one ulp away from them.
SNAP = 1e-6


def _nlerp(v0, v1, f):
    v = (1 - f)[:, None] * v0 + f[:, None] * v1
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def interpolate_frames(r0, r1, a0, a1, b0, b1, f):
    """Poses a fraction ``f`` of the way between two rows (NumPy, float64; the same rule
    as the in-loop :func:`jaxik.paths._table.file_pose`): r linear; a normalized linear
    (nlerp); b nlerp, then made orthogonal to a (one Gram–Schmidt step) and normalized.
    Where ``f == 0`` the first row's numbers are returned exactly."""
    f = np.asarray(f, np.float64)
    r = r0 + f[:, None] * (r1 - r0)
    a = _nlerp(a0, a1, f)
    b = _nlerp(b0, b1, f)
    b = b - np.sum(a * b, axis=1, keepdims=True) * a
    b = b / np.linalg.norm(b, axis=1, keepdims=True)
    at = f[:, None] == 0
    return np.where(at, r0, r), np.where(at, a0, a), np.where(at, b0, b)


def resample(pf: PathFile, dt: float, rows: int | None = None):
    """The file's path at times ``j·dt`` after its first row, ``j = 0 .. rows-1`` (default:
    up to its end, ``ceil(duration/dt) + 1`` rows), held at its last row past its end.

    Returns ``(r, a, b)`` float64 host arrays (rows, 3). Linear in r; nlerp of a and b with
    b made orthogonal to a (:func:`interpolate_frames`). A time within :data:`SNAP` of a
    row's interval from that row is the row itself: a file sampled at ``dt`` from 0 comes
    back unchanged."""
    tt = pf.t - pf.t[0]
    if rows is None:
        rows = rows_to_end(pf.duration, dt)
    tau = np.minimum(np.arange(rows, dtype=np.float64) * dt, tt[-1])
    n = len(tt)
    i = np.clip(np.searchsorted(tt, tau, side="right") - 1, 0, n - 2)  # tt[i] <= tau <= tt[i + 1]
    f = (tau - tt[i]) / (tt[i + 1] - tt[i])
    f = np.where(f <= SNAP, 0.0, f)
    up = f >= 1 - SNAP
    i, f = np.where(up, i + 1, i), np.where(up, 0.0, f)
    i1 = np.minimum(i + 1, n - 1)
    return interpolate_frames(pf.r[i], pf.r[i1], pf.a[i], pf.a[i1], pf.b[i], pf.b[i1], f)


def rows_to_end(duration: float, dt: float) -> int:
    """Samples ``j·dt`` from 0 through a path of ``duration`` s: ``ceil(duration/dt) + 1``
    (a ratio within 1e-9 of an integer counts as that integer)."""
    m = duration / dt
    k = round(m)
    return int(k if abs(m - k) <= 1e-9 * max(1.0, m) else math.ceil(m)) + 1


# ---------------------------------------------------------------- the public pair
def read_path(file, dt: float | None = None) -> Trajectory:
    """A path file (CSV or Parquet, docs/paths.md) as a :class:`jaxik.Trajectory` (float64).

    ``dt=None``: the file's own rows and times, which must then be uniformly spaced (a
    :class:`Trajectory` holds one ``dt``). ``dt``: the path resampled at ``j·dt`` from its
    first row's time through its end, by the rule the ``file`` family uses (linear r, nlerp
    a and b). ``s`` is the polyline's arc length (:func:`arc_length`), as in the family's
    table. A bad file raises :class:`PathFileError` (a ``ValueError``), one line naming the
    file, the row and the column."""
    pf = load_path_file(file)
    if dt is None:
        t, r, a, b = pf.t, pf.r, pf.a, pf.b
        step = np.diff(t)
        if np.any(np.abs(step - step[0]) > 1e-6 * max(float(np.abs(t).max()), 1.0) + 1e-9):
            i = int(np.flatnonzero(np.abs(step - step[0]) > 1e-6 * max(float(np.abs(t).max()), 1.0) + 1e-9)[0]) + 1
            raise PathFileError(f"{pf.file}: row {i + 1}, column 't': the times are not uniformly spaced (a step of "
                                f"{step[i - 1]!r} s after {step[0]!r} s); pass dt= to resample the path")
    else:
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"read_path: dt = {dt!r}: must be a positive number of seconds")
        r, a, b = resample(pf, float(dt))
        t = pf.t[0] + np.arange(len(r), dtype=np.float64) * float(dt)
    return Trajectory(t=t, r=r, a=a, b=b, s=arc_length(r))


def write_path(traj: Trajectory, file) -> None:
    """Write one :class:`jaxik.Trajectory` (no batch axis) as a path file (the format of
    :func:`read_path`, by the name's suffix: ``.csv``, ``.parquet``): the columns ``t, x,
    y, z, ax, ay, az, bx, by, bz`` in float64 (the shortest decimal text that reads back to
    the same number in a CSV), so ``read_path(file)`` gives back ``t``, ``r``, ``a`` and
    ``b`` exactly (``s`` is the file's polyline length)."""
    if not isinstance(traj, Trajectory):
        raise ValueError(f"write_path: traj must be a jaxik.Trajectory, got {type(traj).__name__}")
    t = np.asarray(traj.t, np.float64)
    if t.ndim != 1:
        raise ValueError(f"write_path writes one trajectory: traj.t must be 1-D, got shape {t.shape}")
    file = os.fspath(file)
    fmt = _format(file)
    cols = {"t": t}
    for v, name in ((traj.r, ""), (traj.a, "a"), (traj.b, "b")):
        arr = np.asarray(v, np.float64)
        for j, k in enumerate("xyz"):
            cols[name + k] = arr[:, j]
    df = pd.DataFrame(cols, columns=list(COLUMNS))
    if fmt == "csv":
        # repr of a float64 is its shortest round-trip text (float_format=None does the same in
        # pandas 3; written out here so that older pandas cannot round).
        lines = [",".join(COLUMNS)] + [",".join(repr(float(x)) for x in row) for row in df.to_numpy()]
        with open(file, "w", encoding="utf-8", newline="\n") as f:
            f.write("\n".join(lines) + "\n")
    else:
        df.to_parquet(file, index=False)
