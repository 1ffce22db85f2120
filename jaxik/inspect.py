"""``python -m jaxik.inspect DIR --trajectory I --setting S``: re-run one row of a run
folder into its own Rerun recording (:func:`jaxik.outputs._inspect.inspect_row`)."""

from jaxik.outputs._inspect import Inspection, InspectError, compare, inspect_row, main

__all__ = ["Inspection", "InspectError", "compare", "inspect_row", "main"]

if __name__ == "__main__":
    raise SystemExit(main())
