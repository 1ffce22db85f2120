"""Sweep files: the shipped ones parse; bad ones are refused with file, key and value."""

from pathlib import Path

import numpy as np
import pytest

import jaxik
from jaxik import SweepError, load_sweep, parse_sweep

SWEEPS = Path(__file__).resolve().parents[1] / "sweeps"


def test_shipped_sweeps_parse():
    d = load_sweep(SWEEPS / "default.toml")
    assert d.name == "default" and d.trajectories == 1000 and d.steps == 3001
    assert [s["method"] for s in d.settings] == ["fixed", "relay"] + ["relay"] * 4 + ["gradient", "oracle"]
    assert [(s.get("J_th"), s.get("q7_dot")) for s in d.settings[2:6]] == [(0.8, 0.15), (0.8, 0.6), (0.95, 0.15), (0.95, 0.6)]
    # The yardstick (issue 18): gradient and oracle at their defaults on paths 0..255 only.
    assert d.setting_counts() == (1000,) * 6 + (256, 256) and all(len(s) == 2 for s in d.settings[6:])
    p = load_sweep(SWEEPS / "paper.toml")
    assert [f.name for f in p.families] == ["paper"] and p.dtype == "float64"
    r = load_sweep(SWEEPS / "robustness.toml")
    assert [f.name for f in r.families] == ["seed_like", "spline"]
    assert len(r.settings) == 1 + 4 * 4 * 3 and r.trajectories == 1024
    assert r.families[0].orientation.probability == 0.3


def test_settings_are_built_from_the_keys():
    sw = parse_sweep("""
trajectories = 3
steps = 50
[settings]
omega_max = 2.0
q3_max = 1.2
[grid]
method = ["fixed", "relay"]
indicators = [["J1", "J6"], ["J4"]]
""")
    assert len(sw.settings) == 4
    st = sw.build_settings()
    assert [s.method for s in st] == ["fixed", "fixed", "relay", "relay"]
    np.testing.assert_array_equal(st[0].gen.indicators, [True, False, False, False, False, True])
    np.testing.assert_array_equal(st[1].gen.indicators, [False, False, False, True, False, False])
    np.testing.assert_allclose(st[0].drive.omega_max, 2.0)
    np.testing.assert_allclose(st[0].arm.q_max, [np.pi / 2, np.pi / 2, 1.2, np.pi / 2, np.pi / 2, np.pi / 2])


def test_random_axes_are_seeded_and_in_range():
    text = """
seed = 4
[random]
dq7 = { dist = "loguniform", low = 0.001, high = 0.1, count = 5 }
J_th = { low = 0.8, high = 0.95, count = 2 }
"""
    a, b = parse_sweep(text), parse_sweep(text)
    assert len(a.settings) == 10
    assert [s["dq7"] for s in a.settings] == [s["dq7"] for s in b.settings]
    dq7 = sorted({s["dq7"] for s in a.settings})
    assert len(dq7) == 5 and 0.001 <= dq7[0] and dq7[-1] <= 0.1
    assert all(0.8 <= s["J_th"] <= 0.95 for s in a.settings)
    c = parse_sweep(text.replace("seed = 4", "seed = 5"))
    assert [s["dq7"] for s in c.settings] != [s["dq7"] for s in a.settings]
    assert a.fingerprint() != c.fingerprint() and a.fingerprint() == b.fingerprint()


def test_hold_defaults_to_one_second_and_inf_keeps_the_whole_duration():
    assert parse_sweep("duration = 20.0").hold == 1.0
    inf = parse_sweep("duration = 20.0\nhold = inf")
    assert inf.hold == float("inf") and inf.steps == 2001
    assert parse_sweep("hold = 0").hold == 0.0  # an int is a number of seconds
    assert inf.fingerprint() != parse_sweep("duration = 20.0").fingerprint()  # results differ


@pytest.mark.parametrize(
    "text, match",
    [
        ("J_thr = 0.9", r"unknown key 'J_thr' \(did you mean 'J_th'\?\)"),
        ("[grid]\nq7dot = [0.1]", r"unknown key 'grid.q7dot' \(did you mean 'q7_dot'\?\)"),
        ("[grid]\nJ_th = []", r"grid.J_th = \[\]: empty grid axis"),
        ("[grid]\nJ_th = [0.5, 1.5]", r"grid.J_th\[1\] = 1.5: out of range, must lie in \[0.0, 1.0\]"),
        ("[grid]\nJ_th = 0.9", r"grid.J_th = 0.9: a grid axis must be a list"),
        ("q7_dot = -0.3", r"q7_dot = -0.3: out of range"),
        ("dq7 = 0", r"dq7 = 0.0: out of range, must lie in \(0.0, inf\]"),
        ("q7_dot = 'fast'", r"q7_dot = 'fast': must be a number"),
        ("trajectories = 0", r"trajectories = 0: out of range, must lie in \[1, 2147483647\]"),
        ("trajectories = 2.5", r"trajectories = 2.5: must be an integer"),
        ("steps = 1", r"steps = 1: out of range, must lie in \[2, 2147483647\]"),
        ("dt = -0.01", r"dt = -0.01: out of range, must lie in \(0.0, inf\]"),
        ("hold = -0.5", r"hold = -0.5: out of range, must lie in \[0.0, inf\]"),
        ("hold = nan", r"hold = nan: out of range, must lie in \[0.0, inf\]"),
        ("hold = 'long'", r"hold = 'long': must be a number"),
        ("dtype = 'float16'", r"dtype = 'float16'"),
        ("method = 'hover'", r"method = 'hover': method must be"),
        ("indicators = ['J7']", r"indicators = \['J7'\]"),
        ("[family]\nname = 'helix'", r"family.name = 'helix': unknown family"),
        ("[family]\nname = 'seed_like'\nlenght = [1, 2]", r"unknown key 'family.lenght' \(did you mean 'length'\?\)"),
        ("[family]\nname = 'seed_like'\nlength = [3, 1]", r"family: seed_like.length must be a finite \(low, high\) pair"),
        ("[random]\ndq7 = { low = 0.1, high = 0.01, count = 2 }", r"random.dq7: low = 0.1 > high = 0.01"),
        ("[random]\ndq7 = { low = 0.0, high = 0.01, count = 2, dist = 'loguniform' }", r"random.dq7.low = 0.0"),
        ("[random]\nmethod = { low = 0, high = 1, count = 2 }", r"unknown key 'random.method'"),
        ("x = [", r"not valid TOML"),
    ],
)
def test_bad_sweeps_name_file_key_and_value(text, match):
    with pytest.raises(SweepError, match=match) as err:
        parse_sweep(text, "sweeps/bad.toml")
    assert str(err.value).startswith("sweeps/bad.toml: ")


def test_group_errors_name_the_group():
    text = """
[[group]]
method = "fixed"
[[group]]
method = "relay"
[group.grid]
J_th = [0.9, 2.0]
"""
    with pytest.raises(SweepError, match=r"group\[1\].grid.J_th\[1\] = 2.0"):
        parse_sweep(text, "s.toml")


def test_family_parameters_reach_the_paths():
    sw = parse_sweep("[family]\nname = 'spline'\nwaypoints = 3\ny = [1.1, 1.2]\n")
    fam = sw.families[0]
    assert isinstance(fam, jaxik.Spline) and fam.waypoints == 3
    traj = jaxik.sample_paths(fam, 0, np.arange(4), 20, 0.01)
    assert (np.asarray(traj.r[..., 1]) >= 1.1 - 0.2).all()


def test_the_cli_picks_legacy_fusion_only_for_float32_sweeps():
    from jaxik.runs._cli import LEGACY_FUSION, fast_compile_flags

    f32 = parse_sweep("trajectories = 10\nsteps = 100\n[grid]\nmethod = [\"fixed\", \"relay\"]\n")
    assert fast_compile_flags(f32, "") == LEGACY_FUSION
    assert fast_compile_flags(f32, "--xla_force_host_platform_device_count=2") == \
        f"--xla_force_host_platform_device_count=2 {LEGACY_FUSION}"
    # The user's own choice wins, either way.
    for mine in ("--xla_cpu_use_fusion_emitters=true", "--xla_cpu_use_fusion_emitters=false"):
        assert fast_compile_flags(f32, mine) == mine
    # Never for float64 (a wrong forward-mode tangent there, tests/test_gradient.py).
    f64 = parse_sweep("trajectories = 10\nsteps = 100\ndtype = \"float64\"\n")
    assert fast_compile_flags(f64, "") == "" and fast_compile_flags(f64, "-x") == "-x"


# ---------------------------------------------------------------- a group's own trajectories
GROUPS = """
trajectories = 10
[[group]]
method = "fixed"
[[group]]
method = "relay"
[group.grid]
J_th = [0.8, 0.9]
[[group]]
method = "oracle"
trajectories = 4
"""


def test_a_group_runs_its_own_trajectories_and_an_override_cuts_them():
    sw = parse_sweep(GROUPS)
    assert sw.setting_counts() == (10, 10, 10, 4) and not sw.uniform
    assert all("trajectories" not in s for s in sw.settings)  # a group's count is no setting
    cut = parse_sweep(GROUPS, overrides={"trajectories": 3})  # --trajectories 3: every group at most 3
    assert cut.setting_counts() == (3, 3, 3, 3) and cut.uniform and cut.counts == ()
    assert parse_sweep(GROUPS, overrides={"trajectories": 5}).setting_counts() == (5, 5, 5, 4)
    assert parse_sweep(GROUPS, overrides={"trajectories": 50}).setting_counts() == (50, 50, 50, 4)
    # All groups at the run-level count: the same sweep (and fingerprint) as without the key.
    same = GROUPS.replace("trajectories = 4", "trajectories = 10")
    assert parse_sweep(same).fingerprint() == parse_sweep(GROUPS.replace("trajectories = 4\n", "")).fingerprint()
    assert parse_sweep(GROUPS).fingerprint() != parse_sweep(GROUPS.replace("trajectories = 4", "trajectories = 5")).fingerprint()


@pytest.mark.parametrize(
    "value, match",
    [
        ("11", r"group\[2\].trajectories = 11: more than the run-level trajectories = 10"),  # just above
        ("0", r"group\[2\].trajectories = 0: out of range, must lie in \[1, 2147483647\]"),
        ("2.5", r"group\[2\].trajectories = 2.5: must be an integer"),
        ("true", r"group\[2\].trajectories = True: must be an integer"),
        ("'all'", r"group\[2\].trajectories = 'all': must be an integer"),
    ],
)
def test_a_bad_group_count_names_the_group_key_and_value(value, match):
    with pytest.raises(SweepError, match=match) as err:
        parse_sweep(GROUPS.replace("trajectories = 4", f"trajectories = {value}"), "sweeps/bad.toml")
    assert str(err.value).startswith("sweeps/bad.toml: ")
    assert parse_sweep(GROUPS.replace("trajectories = 4", "trajectories = 10")).uniform  # just inside: all of them


def test_a_group_count_is_refused_where_it_is_no_group_key():
    with pytest.raises(SweepError, match=r"unknown key 'settings.trajectories'"):
        parse_sweep("[settings]\ntrajectories = 3\n")
    with pytest.raises(SweepError, match=r"unknown key 'group\[0\].grid.trajectories'"):
        parse_sweep("[[group]]\n[group.grid]\ntrajectories = [3, 4]\n")
    # The default (no run-level key): a group's count is at most the declared 256.
    with pytest.raises(SweepError, match=r"group\[0\].trajectories = 257: more than the run-level trajectories = 256"):
        parse_sweep("[[group]]\ntrajectories = 257\n")
