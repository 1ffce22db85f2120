"""The method registry: named resolvers of q7 (the contract is in :mod:`jaxik._methods`)."""

# _methods first: it registers the built-in methods, importing _gradient and _oracle.
from ._methods import FIXED, RELAY, Method, get, names, register, registered, unregister  # isort: skip
from ._gradient import GRADIENT
from ._oracle import ORACLE

__all__ = ["FIXED", "GRADIENT", "ORACLE", "RELAY", "Method", "get", "names", "register", "registered", "unregister"]
