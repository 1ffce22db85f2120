"""Reports from a small sweep of real ``jaxik.simulate`` runs: the numbers printed in
report.md / report.html and quoted in the findings must equal those recomputed here from
runs.parquet with pandas (and a Wilson interval written out independently)."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import jaxik
import reports
from jaxik.table import metrics_columns, settings_frame
from reports import _analysis, _paper
from reports.__main__ import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
STEPS, DT, SPEED = 300, 0.01, 0.3
GRID = [(0.8, 0.2), (0.8, 0.4), (0.9, 0.2), (0.9, 0.4)]


def _path(y0, start, heading, lengths, curv):
    geom = jaxik.planar_path(y0, start, heading, jnp.asarray(lengths), jnp.asarray(curv))
    return jaxik.Path(geometry=geom, orientation=jaxik.constant_orientation())


# Short paths in front of the arm (two segments each, so that they stack into one batch
# for a single jaxik.sample), chosen to give every outcome: clean runs, jumps (x* − q7
# crossing 0), q2/q3 limit violations, unreachable stops and a relay dead end.
PATHS = [
    (1.2, [0.1, 0.4], 0.0, [0.45, 0.45], [0.0, 0.0]),
    (1.2, [-0.45, 0.4], 0.0, [0.45, 0.45], [0.0, 0.0]),
    (1.1, [0.2, 0.2], 1.0, [0.4, 0.5], [0.0, 2.0]),
    (1.2, [0.3, 0.5], 0.0, [0.45, 0.45], [0.0, 0.0]),
    (1.0, [0.5, 0.4], 0.0, [0.45, 0.45], [0.0, 0.0]),
    (1.25, [0.05, 0.3], 0.3, [0.3, 0.6], [0.0, -3.0]),
    (0.8, [0.3, 0.5], 0.0, [0.45, 0.45], [0.0, 0.0]),
    (0.3, [0.0, 1.0], 1.2, [0.45, 0.45], [0.0, 0.0]),
]


@pytest.fixture(scope="module")
def trajectories() -> list:
    batch = _stack([_path(*p) for p in PATHS])
    tr = jaxik.sample(batch, STEPS, DT, SPEED)
    return [jaxik.Trajectory(t=tr.t[i], r=tr.r[i], a=tr.a[i], b=tr.b[i], s=tr.s[i]) for i in range(len(PATHS))]


SETTINGS = [jaxik.Settings(gen=jaxik.GeneratorParams(enabled=False))] + [
    jaxik.Settings(gen=jaxik.GeneratorParams(J_th=j, q7_dot=v)) for j, v in GRID
]


def _stack(xs):
    return jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *xs)


@pytest.fixture(scope="module")
def runs(trajectories) -> pd.DataFrame:
    metrics, settings, ids, sidx = [], [], [], []
    for i, traj in enumerate(trajectories):
        for k, s in enumerate(SETTINGS):
            metrics.append(jaxik.simulate(traj, s.arm, s.gen, s.drive, s.metric).metrics)
            settings.append(s)
            ids.append(i)
            sidx.append(k)
    n = len(ids)
    cols = {"trajectory": np.asarray(ids), "family": np.full(n, "planar"), "seed": np.zeros(n, int),
            "setting": np.asarray(sidx)}
    cols.update({k: v.to_numpy() for k, v in settings_frame(settings).items()})
    cols.update(metrics_columns(_stack(metrics)))
    return pd.DataFrame(cols)


@pytest.fixture(scope="module")
def sweep_dir(runs, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sweep")
    runs.to_parquet(d / "runs.parquet")
    return d


@pytest.fixture(scope="module")
def paper_runs(trajectories):
    traj = _paper.paper_trajectory(SPEED, DT)
    return (jaxik.simulate(traj, gen=jaxik.GeneratorParams(enabled=False)),
            jaxik.simulate(traj, gen=jaxik.GeneratorParams()))


# ---------------------------------------------------------------- independent numbers
def wilson95(k: int, n: int):
    z = 1.959963984540054
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(c - h, 0.0), min(c + h, 1.0)


def rate_text(k: int, n: int) -> str:
    lo, hi = wilson95(k, n)
    return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def cell_text(k: int, n: int) -> str:
    """A table cell: the rate and its interval; the exact bounds 0 and 100 print bare."""
    lo, hi = wilson95(k, n) if 0 < k < n else ((0.0, wilson95(k, n)[1]) if k == 0 else (wilson95(k, n)[0], 1.0))
    b = lambda v: "0" if v == 0 else "100" if v == 1 else f"{100 * v:.1f}"  # noqa: E731
    return f"{100 * k / n:.1f} [{b(lo)}–{b(hi)}]"


RATE_COLS = {"drivable %": "drivable", "smooth %": "smooth", "clean completion %": "clean",
             "completion %": "completed", "jump %": "has_jump", "violation %": "has_violation",
             "dead end %": "dead_end", "unreachable %": "unreachable"}


def expected_rows(runs: pd.DataFrame) -> dict[int, dict[str, str]]:
    out = {}
    for s, g in runs.groupby("setting"):
        n = len(g)
        row = {"n": str(n)}
        for head, col in RATE_COLS.items():
            row[f"{head} [95 % CI]"] = cell_text(int(g[col].sum()), n)
        for col, title in (("base_travel", "base travel (m)"), ("contour_max", "contour error (m)")):
            x = g[col].astype(float)
            row[f"{title} median / p95 / max"] = " / ".join(f"{v:.4g}" for v in (x.median(), x.quantile(0.95), x.max()))
        out[int(s)] = row
    return out


def md_table(md: str) -> tuple[list[str], list[list[str]]]:
    """The per-setting tables of a report (levels, failures, motion), joined by setting."""
    lines = md.splitlines()
    split = lambda line: [c.strip() for c in line.strip().strip("|").split(" | ")]  # noqa: E731
    merged: dict[str, dict[str, str]] = {}
    for start in (i for i, line in enumerate(lines) if line.startswith("| setting |")):
        header = split(lines[start])
        for line in lines[start + 2:]:
            if not line.startswith("|"):
                break
            cells = dict(zip(header, split(line)))
            merged.setdefault(cells["setting"], {}).update(cells)
    header = list(dict.fromkeys(k for c in merged.values() for k in c))
    return header, [[c.get(h, "") for h in header] for c in merged.values()]


def check_table(md: str, runs: pd.DataFrame):
    header, rows = md_table(md)
    want = expected_rows(runs)
    assert len(rows) == len(want) == 5
    for r in rows:
        cells = dict(zip(header, r))
        exp = want[int(cells["setting"])]
        for key, value in exp.items():
            assert cells[key] == value, (cells["setting"], key)
    labels = {int(dict(zip(header, r))["setting"]): dict(zip(header, r))["method and parameters"] for r in rows}
    assert labels[0] == "fixed"
    assert labels[1] == "relay J_th=0.8 q7_dot=0.2" and labels[4] == "relay J_th=0.9 q7_dot=0.4"
    return labels


# ---------------------------------------------------------------- tests
@pytest.mark.e2e
def test_cli_report_numbers_equal_the_parquet(sweep_dir, runs):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-m", "reports", str(sweep_dir)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    md = (sweep_dir / "report.md").read_text()
    html = (sweep_dir / "report.html").read_text()
    labels = check_table(md, runs)

    # Figures: written next to report.md and linked; embedded (not linked) in the html.
    linked = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert {"figures/heatmap_planar.png", "figures/fixed_vs_relay.png", "figures/distributions.png"} <= set(linked)
    for f in linked:
        assert (sweep_dir / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    srcs = re.findall(r"""(?:src|href)\s*=\s*["']([^"']*)""", html)
    assert len(srcs) == len(linked) and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "<link" not in html and "<script" not in html
    for cell in expected_rows(runs)[0].values():
        assert f"<td>{cell}</td>" in html

    # The findings quote the same numbers: the best relay setting (highest Wilson lower
    # bound at the strictest level, drivable, then its rate, then the clean bound and rate,
    # then the smaller median base travel).
    relay = runs[runs["method"] == "relay"]
    stats = relay.groupby("setting").agg(k=("drivable", "sum"), n=("drivable", "size"), kc=("clean", "sum"),
                                         travel=("base_travel", "median"))
    stats["lo"] = [wilson95(int(k), int(n))[0] for k, n in zip(stats["k"], stats["n"])]
    stats["lo_c"] = [wilson95(int(k), int(n))[0] for k, n in zip(stats["kc"], stats["n"])]
    stats["p"], stats["pc"] = stats["k"] / stats["n"], stats["kc"] / stats["n"]
    best = stats.assign(t=-stats["travel"]).sort_values(["lo", "p", "lo_c", "pc", "t"], ascending=False).index[0]
    kb, nb = int(stats.loc[best, "k"]), int(stats.loc[best, "n"])
    assert f"best by the drivable level: {labels[best]}, {rate_text(kb, nb)}." in md
    fixed = runs[runs["method"] == "fixed"]
    kf, nf = int(fixed["clean"].sum()), len(fixed)
    # The sweep has no seed's setting (J_th 0.9, q7_dot 0.3): the best one is compared with the fixed base.
    assert not (np.isclose(relay["J_th"], 0.9) & np.isclose(relay["q7_dot"], 0.3)).any()
    kc = int(stats.loc[best, "kc"])
    assert (f"The best relay setting ({labels[best]}) minus the fixed base: clean completion "
            f"{100 * (kc / nb - kf / nf):+.1f} points [") in md
    assert f"The fixed base: {int((~fixed['clean']).sum())}/{nf} not clean (" in md
    assert f"{int(fixed['unreachable'].sum())} unreachable" in md
    ch = relay.groupby("setting")["base_direction_changes"].median()
    top = ch.sort_values(ascending=False, kind="stable")
    if top.iloc[0] > 0:
        assert f"Most chatter: {labels[top.index[0]]}, median {top.iloc[0]:.4g} base direction changes" in md
    else:
        assert "The relay does not chatter" in md


@pytest.fixture(scope="module")
def built(sweep_dir, paper_runs, tmp_path_factory):
    """One report of the sweep, built through the API with the seed's scenario given as a
    function (``calls`` counts its calls): the tests below read it; a report costs seconds
    of figures, so each build that only reads the same output is shared."""
    d = tmp_path_factory.mktemp("built")
    shutil.copy(sweep_dir / "runs.parquet", d / "runs.parquet")
    calls = []
    out = reports.build_report(d, paper_runs=lambda: calls.append(1) or paper_runs)
    return d, calls, out


def test_build_report_api_with_paper_runs(built, runs, paper_runs):
    d, _, out = built
    assert out["md"] == d / "report.md" and out["html"].is_file()
    # The pair itself is taken as the function's result is (the build above passes a function).
    fixed, relay = _paper.as_pair(paper_runs)
    assert fixed is paper_runs[0] and relay is paper_runs[1]
    check_table(out["md"].read_text(), runs)

    summ = out["summary"].set_index("setting")
    for s, g in runs.groupby("setting"):
        k, n = int(g["has_violation"].sum()), len(g)
        assert summ.loc[s, "violation_rate"] == k / n
        assert summ.loc[s, "violation_lo"] == pytest.approx(wilson95(k, n)[0], abs=1e-12)
        assert summ.loc[s, "contour_max_p95"] == pytest.approx(g["contour_max"].astype(float).quantile(0.95), rel=1e-12)

    # Every finding is in the findings markdown and in the report; robust settings are
    # exactly those whose Wilson lower bound reaches the level.
    md = out["md"].read_text()
    for f in out["findings"]:
        assert f["text"] in out["findings_md"] and f["text"] in md
        assert len(f["text"]) <= 200, f["text"]  # short bullets: two lines at most
    # No oracle in this sweep: the summary (before the first table) says there is no yardstick.
    assert md.split("\n\n")[1].startswith("No oracle in this sweep, so no yardstick")
    robust = [f for f in out["findings"] if f["topic"] == "robust" and f["values"]["method"] == "relay"][0]
    lows = {s: wilson95(int(g["clean"].sum()), len(g))[0] for s, g in runs[runs["method"] == "relay"].groupby("setting")}
    assert sorted(robust["values"]["robust_settings"]) == sorted(s for s, lo in lows.items() if lo >= 0.9)

    # The seed's scenario: both runs drawn, events read from the histories.
    assert {p.name for p in out["figures"]} >= {"paper_fixed.png", "paper_relay.png"}
    paper = {f["values"]["method"]: f for f in out["findings"] if f["topic"] == "paper"}
    for method, run in zip(("fixed", "relay"), paper_runs):
        v = paper[method]["values"]
        assert len(v["jumps"]) == int(np.asarray(run.jump).sum())
        assert v["completed"] == bool(run.metrics.completed)
        assert v["base_travel"] == pytest.approx(float(run.metrics.base_travel))
        for j, iv in v["violations"].items():
            i = int(j[1:]) - 1
            steps = int(np.asarray(run.violation)[:, i].sum())
            assert steps == sum(round((b - a) / DT) + 1 for a, b in iv)
    fixed_jumps = paper["fixed"]["values"]["jumps"]
    if fixed_jumps:
        e = fixed_jumps[0]
        assert f"{e['joint']} {e['dq']:+.2f} rad at {e['time']:.2f} s" in md


def test_several_families_and_no_grid(runs, tmp_path):
    # Two families, and only J_th varies in the second: its heatmap is skipped with a note.
    a = runs.copy()
    b = runs[runs["J_th"].isin([0.8]) | (runs["method"] == "fixed")].copy()
    b = b[(b["method"] == "fixed") | np.isclose(b["q7_dot"], 0.4)]
    b["family"] = "other"
    two = pd.concat([a, b], ignore_index=True)
    two.to_parquet(tmp_path / "runs.parquet")
    out = reports.build_report(tmp_path)
    md = out["md"].read_text()
    assert "| family | setting |" in md
    assert any("other: no J_th × q7_dot grid" in n for n in out["notes"])
    assert sorted(p.name for p in out["figures"] if p.name.startswith("heatmap")) == [
        "heatmap_drivable_planar.png", "heatmap_planar.png"]
    assert "## other" in out["findings_md"] and "## planar" in out["findings_md"]
    over = out["findings"][0]["text"]
    assert "planar: 8 trajectories × 5 settings (1 fixed, 4 relay)" in over
    assert "other: 8 trajectories × 2 settings (1 fixed, 1 relay)" in over

    # Without the engine's identifiers a setting is a combination of setting columns,
    # and stop reasons may come as codes.
    bare = runs.drop(columns=["setting", "family", "trajectory", "seed"])
    bare["stop_reason"] = bare["stop_reason"].map({r: i for i, r in enumerate(jaxik.STOP_REASONS)})
    d = tmp_path / "bare"
    d.mkdir()
    out = reports.build_report(d, runs=bare)
    check_table(out["md"].read_text(), runs)


def test_a_figure_drawn_once_is_savefigs_png_byte_for_byte(runs, paper_runs, monkeypatch):
    """reports._figures._png lays out and renders a figure in one draw, where savefig draws
    it twice (a layout pass that renders nothing, then the render): the same bytes, for
    figures with a constrained layout, colour bars, legends and shared axes."""
    import io

    from reports import _figures

    summ = _analysis.summary_table(runs, None)

    def figures():
        heat, _ = _figures.heatmaps(summ)
        return [*heat, *_figures.distributions(runs),
                _figures.paper_figure("paper_relay", "the seed's scenario", paper_runs[1])]

    once = [f.png for f in figures()]

    def savefig(fig):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=_figures.DPI)
        return buf.getvalue()

    monkeypatch.setattr(_figures, "_png", savefig)
    saved = [f.png for f in figures()]
    assert len(once) == 3 and all(p[:8] == b"\x89PNG\r\n\x1a\n" for p in once)
    assert once == saved


def test_newcombe_matches_the_published_example():
    # Newcombe (1998), Stat. Med. 17:873, table II, example (a): 56/70 − 48/80, method 10.
    d, lo, hi = _analysis.newcombe(56, 70, 48, 80)
    assert d == pytest.approx(0.2)
    assert lo == pytest.approx(0.0524, abs=1e-4) and hi == pytest.approx(0.3339, abs=1e-4)


@pytest.mark.e2e
def test_bad_input_exits_2_with_a_clear_message(runs, tmp_path, capsys):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    res = subprocess.run([sys.executable, "-m", "reports", str(tmp_path)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "runs.parquet: no runs table here" in res.stderr
    assert not (tmp_path / "report.html").exists()

    cases = {
        "garbage": (b"not a parquet file", "cannot be read as a parquet table"),
        "columns": (runs.drop(columns=["contour_max", "jumps_q4"]), "missing column(s) contour_max, jumps_q4"),
        "empty": (runs.iloc[:0], "the table has no rows"),
        "method": (runs.assign(method="hover"), "column 'method' holds ['hover']"),
        "nan": (runs.assign(base_travel=np.nan), "column 'base_travel' must be numeric"),
    }
    for name, (content, message) in cases.items():
        d = tmp_path / name
        d.mkdir()
        if isinstance(content, bytes):
            (d / "runs.parquet").write_bytes(content)
        else:
            content.to_parquet(d / "runs.parquet")
        assert cli_main([str(d)]) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("error: ") and message in err, (name, err)
        assert not (d / "report.md").exists()
    with pytest.raises(reports.ReportError, match="no such directory"):
        reports.build_report(tmp_path / "nowhere")


@pytest.mark.e2e  # re-simulates the seed's scenario, as a whole run's report does
def test_paper_family_is_resimulated_with_the_sweeps_settings(runs, paper_runs, tmp_path):
    (tmp_path / "meta.json").write_text('{"dt": 0.01, "dtype": "float32"}')
    runs.assign(family="paper").to_parquet(tmp_path / "runs.parquet")
    out = reports.build_report(tmp_path)
    paper = {f["values"]["method"]: f["values"] for f in out["findings"] if f["topic"] == "paper"}
    # No seed setting in the grid: the best relay setting (jaxik.stats.reference_pair) and the fixed base.
    summ = out["summary"]
    _, relay_row = jaxik.stats.reference_pair(summ, "paper")
    traj = jaxik.paper_path(dt=DT)
    relay = jaxik.Settings(gen=jaxik.GeneratorParams(J_th=float(relay_row["J_th"]), q7_dot=float(relay_row["q7_dot"])))
    for method, m in (("fixed", paper_runs[0].metrics), ("relay", jaxik.simulate(traj, relay).metrics)):
        assert paper[method]["base_travel"] == pytest.approx(float(m.base_travel))
        assert len(paper[method]["jumps"]) == int(np.sum(m.jumps))
        assert paper[method]["stop_reason"] == jaxik.STOP_REASONS[int(m.stop_reason)]
    assert (tmp_path / "figures" / "paper_relay.png").is_file()


def test_paper_trajectory_follows_the_sweeps_dt_speed_and_dtype():
    """The old paper_trajectory called paper_path() with no arguments: dt 0.01, 0.3 m/s, float32."""
    traj = _paper.paper_trajectory(0.2, 0.05, "float64")
    t, s = np.asarray(traj.t), np.asarray(traj.arc_length)
    assert t.dtype == np.float64 and np.asarray(traj.r).dtype == np.float64
    np.testing.assert_allclose(np.diff(t), 0.05, rtol=1e-12)
    np.testing.assert_allclose(np.diff(s)[:-1], 0.2 * 0.05, rtol=1e-9)  # the last step ends at the path's end
    total = float(jaxik.paper_path().arc_length[-1])  # the same path to its end
    assert s[-1] == pytest.approx(total, abs=1e-5) and len(t) == math.ceil(total / 0.01 - 1e-9) + 1
    meta = _paper.sweep_meta(Path("/nonexistent"))
    assert meta == {"dt": 0.01, "dtype": "float32", "steps": None}


def test_paper_runs_as_a_function_called_for_its_section(built, sweep_dir, tmp_path):
    _, calls, out = built
    assert calls == [1] and {p.name for p in out["figures"]} >= {"paper_fixed.png", "paper_relay.png"}
    shutil.copy(sweep_dir / "runs.parquet", tmp_path / "runs.parquet")

    def broken():
        raise RuntimeError("no scenario")

    out = reports.build_report(tmp_path, paper_runs=broken)
    assert "The seed's scenario could not be simulated (RuntimeError: no scenario)." in out["notes"]
    assert not {p.name for p in out["figures"]} & {"paper_fixed.png", "paper_relay.png"}


def test_each_heatmap_names_its_level(built):
    # The facet loop once reused the level's title variable: the figures read " rate".
    md = built[2]["md"].read_text()
    assert "Clean completion over J_th × q̇7*" in md and "Each cell: clean completion rate," in md
    assert "Each cell:  rate" not in md and "![ over" not in md


# ---------------------------------------------------------------- issue 17: links, foreign tables, escaping
def test_python_m_reports_never_writes_or_deletes_through_a_figures_link(sweep_dir, tmp_path, capsys):
    d = tmp_path / "run"
    d.mkdir()
    shutil.copy(sweep_dir / "runs.parquet", d / "runs.parquet")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "holiday.png").write_bytes(b"the user's photo")
    (d / "figures").symlink_to(mine, target_is_directory=True)
    assert cli_main([str(d), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"{d / 'figures'}: is a symbolic link" in err
    assert sorted(os.listdir(mine)) == ["holiday.png"] and not (d / "report.md").exists()
    (d / "figures").unlink()
    (d / "figures").mkdir()
    (d / "figures" / "old.png").symlink_to(mine / "holiday.png")  # a link among the figures, too
    assert cli_main([str(d), "-q"]) == 2 and "old.png: is a symbolic link" in capsys.readouterr().err
    assert (mine / "holiday.png").read_bytes() == b"the user's photo"


def test_a_runs_table_of_another_run_is_refused(sweep_dir, runs, tmp_path, capsys):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from jaxik.runs._folder import FINGERPRINT_KEY

    n = len(runs)
    for name, meta, why in [
        ("rows", {"fingerprint": "aaaa", "rows": n + 1}, f"{n} rows, but"),
        ("planned", {"trajectories": 3, "settings": 5, "families": ["planar"]}, "records 15"),
        ("families", {"rows": n, "families": ["seed_like"]}, "families ['planar'], but"),
        ("fingerprint", {"fingerprint": "0123456789abcdef", "rows": n}, "written by another sweep (fingerprint aaaa"),
        ("corrupt", "{not json", "meta.json: cannot be read: not valid JSON"),
    ]:
        d = tmp_path / name
        d.mkdir()
        table = pa.Table.from_pandas(runs, preserve_index=False)
        pq.write_table(table.replace_schema_metadata({**table.schema.metadata, FINGERPRINT_KEY: b"aaaa"}),
                       d / "runs.parquet")
        (d / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
        assert cli_main([str(d), "-q"]) == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and why in err, (name, err)
        assert not (d / "report.md").exists()


def test_user_strings_are_escaped_in_report_md_and_html(runs, tmp_path):
    from reports._render import Doc, to_html, to_markdown

    evil = "<img src=x onerror=alert(1)> & `code` [link](javascript:alert(1)) | cell"
    doc = Doc()
    doc.h(2, evil)
    doc.p(evil)
    doc.note(evil)
    doc.ul([evil])
    doc.table(["h", evil], [[evil, "x"]])
    md, html = to_markdown(doc), to_html(doc, evil)
    assert "<img" not in md and "<img" not in html and "](javascript" not in md.replace("\\](", "")
    assert md.count("&lt;img src=x onerror=alert(1)&gt; &amp; \\`code\\` [link\\](javascript") == 6
    assert "\\| cell" in md
    # Through a whole report: a family name of a table built elsewhere (the labels of a sweep are checked).
    hostile = runs.assign(family="fam<script>alert(1)</script>")
    hostile.to_parquet(tmp_path / "runs.parquet")
    out = reports.build_report(tmp_path, simulate_paper=False)
    for text in (out["md"].read_text(), out["html"].read_text(), out["findings_md"]):
        assert "<script>" not in text and "fam&lt;script&gt;" in text
