"""The method registry: named resolvers of q7 (the contract is in :mod:`jaxik._methods`)."""

from ._methods import FIXED, RELAY, Method, get, names, register, registered, unregister

__all__ = ["FIXED", "RELAY", "Method", "get", "names", "register", "registered", "unregister"]
