"""What the Rerun recording's modules share: the two timelines, entity-path joining and
the joint palette (the run's q and J plots, the overview's rate lines)."""

from __future__ import annotations

TIMELINE = "time"
SETTING_TIMELINE = "setting"

_JOINT_COLORS = [
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40),
    (148, 103, 189), (140, 86, 75), (227, 119, 194),
]


def _path(*parts: str) -> str:
    return "/".join(p.strip("/") for p in parts if p.strip("/"))
