"""Inverse trigonometric functions used by the IK.

Kept in one place so that the IK's accuracy/speed trade-off is decided here only.
Currently these are the exact XLA functions for every dtype.
"""

from __future__ import annotations

import jax.numpy as jnp


def atan2(y, x):
    return jnp.arctan2(y, x)


def arccos(x):
    return jnp.arccos(x)


def arcsin(x):
    return jnp.arcsin(x)
