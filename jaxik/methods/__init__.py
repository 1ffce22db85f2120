"""The methods: named resolvers of q7, one module each, registered here in one place.

The contract is :mod:`jaxik.core._registry`'s (which knows no method): ``fixed``
(:mod:`._fixed`), the seed's ``relay`` (:mod:`._relay`), the ``gradient`` resolver
(:mod:`._gradient`), the feasibility ``oracle`` (:mod:`._oracle`; its DP is
:mod:`._oracle_dp`, and the plan follower that replays its plans :mod:`._plan`) and the
``preview`` generator, which looks ahead along the program path (:mod:`._preview`).
"""

from jaxik.core._registry import Method, Stages, get, names, register, registered, unregister
from jaxik.methods._fixed import FIXED
from jaxik.methods._gradient import GRADIENT
from jaxik.methods._oracle import ORACLE
from jaxik.methods._preview import PREVIEW, PreviewParams
from jaxik.methods._relay import RELAY

for _m in (FIXED, RELAY, GRADIENT, ORACLE, PREVIEW):
    register(_m)

__all__ = ["FIXED", "GRADIENT", "ORACLE", "PREVIEW", "RELAY", "Method", "PreviewParams", "Stages", "get", "names",
           "register", "registered", "unregister"]
