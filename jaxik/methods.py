"""The method registry: named resolvers of q7 (the contract is in :mod:`jaxik._methods`)."""

from ._gradient import GRADIENT
from ._methods import FIXED, RELAY, Method, get, names, register, registered, unregister
from ._oracle import ORACLE

__all__ = ["FIXED", "GRADIENT", "ORACLE", "RELAY", "Method", "get", "names", "register", "registered", "unregister"]
