"""The engine layer: the metrics, the one step, ``simulate`` (one trajectory) and the batch kernel.

It is handed :class:`jaxik.methods.Method` objects and never looks a method up by name
except at its public boundary (``jaxik.simulate``)."""
