"""The report's opening summary: at most :data:`MAX_WORDS` words, before the first table.

It opens with the yardstick's sentence (:func:`jaxik.stats._yardstick.sentence`, the CLI's
leading line): the feasible share (and the share within the drives), each q7 resolver's
recall at the clean and drivable levels with their intervals; then the best setting by the
strictest level (:func:`jaxik.stats.best_setting`; with the number of paths it ran when
the settings ran different numbers, a group's own ``trajectories``). A sweep with several families is
summarised over all their paths at once (rows pair by family and trajectory); the
per-family numbers are in the comparison section. Without an oracle there is no
yardstick: the summary says so and gives the strictest level's rate instead.
"""

from __future__ import annotations

import pandas as pd

from jaxik.stats import best_setting
from jaxik.stats._yardstick import sentence, yardstick

from ._analysis import RATE_TITLES, fmt_rate, levels

MAX_WORDS = 150


def _named(runs: pd.DataFrame, row) -> str:
    """A setting as the sweep names it (its group's label, as the yardstick's sentence does)
    with its description (method and parameters) after it, when the two differ."""
    own = runs.loc[(runs["family"] == row["family"]) & (runs["setting"] == row["setting"]), "label"] \
        if "label" in runs else pd.Series(dtype=object)
    lab = own.iloc[0] if len(own) and isinstance(own.iloc[0], str) and own.iloc[0] else None
    return row["label"] if lab is None or lab == row["label"] else f"{lab} ({row['label']})"


def _best(runs: pd.DataFrame, summ: pd.DataFrame, level: str) -> str:
    parts = []
    many = summ["family"].nunique() > 1
    for fam, s in summ.groupby("family", sort=False):
        b = best_setting(s[s["method"] != "fixed"])
        if b is None:
            continue
        where = f" ({fam})" if many else ""
        # Settings of one family on different numbers of paths (a group's own trajectories): say which n.
        of = f" of {int(b['n'])} paths" if "n" in s and s["n"].nunique() > 1 else ""
        parts.append(f"{_named(runs, b)}{where}, {fmt_rate(b[f'{level}_rate'], b[f'{level}_lo'], b[f'{level}_hi'])}{of}")
    if not parts:
        return ""
    return f"Best setting by the {RATE_TITLES.get(level, level)} rate: " + "; ".join(parts) + "."


def summary_text(runs: pd.DataFrame, summ: pd.DataFrame) -> str:
    """The summary paragraph of a report of ``runs`` (all rows, the oracle's included) and
    ``summ`` (the resolvers' per-setting summary, :func:`reports._analysis.summary_table`)."""
    lv = levels(summ)
    strict = lv[0] if lv else "clean"
    fams = list(dict.fromkeys(runs["family"]))
    y = yardstick(runs, pooled=True).get("all")
    what = f"{fams[0]} paths" if len(fams) == 1 else f"paths of {len(fams)} families"
    if y is None:
        title = RATE_TITLES.get(strict, strict)
        parts = []
        for _, r in summ.head(4).iterrows():
            where = f" ({r['family']})" if len(fams) > 1 else ""
            parts.append(f"{r['label']}{where} {fmt_rate(r[f'{strict}_rate'], r[f'{strict}_lo'], r[f'{strict}_hi'])}")
        more = f" (and {len(summ) - 4} more settings)" if len(summ) > 4 else ""
        text = ("No oracle in this sweep, so no yardstick of what is achievable (add a group with "
                f"method = \"oracle\"). The {title} rate of {what}: " + "; ".join(parts) + more + ".")
    else:
        # The CLI's leading line (one definition): each resolver's recall at both levels.
        text = sentence(what, y) + " Feasible: some base motion follows the path cleanly"
        text += "; within the drives: within the drives' rate limits too." if y["drive_feasible"] is not None else "."
    best = _best(runs, summ, strict)
    out = text + (" " + best if best else "")
    if len(out.split()) > MAX_WORDS:  # many families: the first one's best, the rest are in the tables
        first = summ[summ["family"] == summ["family"].iloc[0]]
        out = text + f" Best setting by the {RATE_TITLES.get(strict, strict)} rate: see the levels table."
        alt = text + " " + _best(runs, first, strict)[:-1] + " (other families: the levels table)."
        out = alt if len(alt.split()) <= MAX_WORDS else out
    return out
