"""Which settings of a sweep are representative: the one place that chooses them.

From a per-(family, setting) summary (:func:`jaxik.stats.summarize` rows with
``clean_lo``, ``clean_rate``, ``base_travel_median``): the seed's relay setting (if the
sweep has it), the best relay setting, and the fixed-base setting matched to a relay
setting. ``jaxik.run_sweep`` (worst trajectories and the seed's scenario in the
recording) and ``python -m reports`` (findings, figures, the seed's scenario) both call
:func:`representatives` and :func:`reference_pair`, so they look at the same settings.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from jaxik.core._params import GeneratorParams
from jaxik.core._schema import specs
from jaxik.core import _registry as _methods
from jaxik.core._params import Settings
from jaxik.batch._table import settings_columns
from jaxik.batch._table import setting_columns


# The seed's two tuning parameters of the relay (its fig. 7), declared in
# jaxik.core._params.GeneratorParams: the axes of the heatmaps, the columns of the CLI table.
RELAY_AXES = ("J_th", "q7_dot")


def generator_columns() -> tuple[str, ...]:
    """Setting columns only a q7 resolver reads (the fixed base ignores them): the
    generator's and every method's own parameters."""
    cols = [c for s in specs(GeneratorParams) for c in s.columns()]
    for m in _methods.registered():
        cols += [s.key for s in (specs(m.params) if m.params is not None else ())]
    return tuple(cols)


def seed_generator() -> dict:
    """The seed's generator settings as runs-table columns: the declared defaults."""
    cols = settings_columns(Settings())
    return {c: cols[c][0].item() for s in specs(GeneratorParams) for c in s.columns()}


def is_seed_setting(row) -> bool:
    """Does a summary (or runs) row use the seed's generator settings?"""
    for c, v in seed_generator().items():
        if c not in row or pd.isna(row[c]):
            return False
        if isinstance(v, bool):
            if bool(row[c]) != v:
                return False
        elif not np.isclose(float(row[c]), v, rtol=1e-6, atol=1e-9):
            return False
    return True


def best_setting(rows: pd.DataFrame):
    """The setting with the highest lower 95 % bound at the strictest level the rows hold
    (drivable, else smooth, else clean: a setting clean but never drivable is not "best";
    issue 18), then its rate, then the clean bound and rate, then least base travel."""
    if len(rows) == 0:
        return None
    strict = next((lv for lv in ("drivable", "smooth") if f"{lv}_lo" in rows and rows[f"{lv}_lo"].notna().any()),
                  "clean")
    keys = list(dict.fromkeys([f"{strict}_lo", f"{strict}_rate", "clean_lo", "clean_rate"]))
    key = rows.assign(_t=-rows["base_travel_median"]).sort_values(
        keys + ["_t", "setting"], ascending=[False] * len(keys) + [False, True])
    return key.iloc[0]


def matched_fixed(summ: pd.DataFrame, relay_row):
    """The fixed-base setting of the same family that agrees with ``relay_row`` on every
    setting column the fixed base reads (all but the generator's); ``None`` if there is
    none. With several (a fixed base crossed with a generator grid) the first is used:
    they are the same runs."""
    if relay_row is None:
        return None
    fixed = summ[(summ["family"] == relay_row["family"]) & (summ["method"] == "fixed")]
    if len(fixed) == 0:
        return None
    gen = generator_columns()
    cols = [c for c in setting_columns() if c not in gen and c != "method"
            and c in fixed.columns and c in relay_row.index]
    ok = np.ones(len(fixed), bool)
    for c in cols:
        a, b = fixed[c].to_numpy(), relay_row[c]
        ok &= (a == b) if not isinstance(b, (float, np.floating)) else np.isclose(a.astype(float), float(b))
    if ok.any():
        return fixed[ok].iloc[0]
    return fixed.iloc[0] if len(fixed) == 1 else None


def representatives(summ_f: pd.DataFrame) -> list[tuple[str, pd.Series]]:
    """The relay settings looked at closely, in order: the seed's (if swept) and the best."""
    relay = summ_f[summ_f["method"] == "relay"]
    refs = []
    seed = relay[[is_seed_setting(r) for _, r in relay.iterrows()]] if len(relay) else relay
    if len(seed):
        refs.append(("the seed's settings", seed.iloc[0]))
    best = best_setting(relay)
    if best is not None and not any(r["setting"] == best["setting"] for _, r in refs):
        refs.append(("the best relay setting", best))
    return refs


def reference_pair(summ: pd.DataFrame, family: str | None = None):
    """``(fixed row, relay row)`` of one family (default: the first): the first
    representative relay setting and its matched fixed base (else the first fixed
    setting); either is ``None`` when the family has no setting of that method."""
    if family is None and len(summ):
        family = summ["family"].iloc[0]
    fam = summ[summ["family"] == family]
    refs = representatives(fam)
    relay = refs[0][1] if refs else None
    fixed = matched_fixed(fam, relay)
    if fixed is None and (fam["method"] == "fixed").any():
        fixed = fam[fam["method"] == "fixed"].iloc[0]
    return fixed, relay
