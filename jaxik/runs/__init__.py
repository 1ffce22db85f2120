"""The runs layer: sweep files, the output folder (marker, lock, parts), orchestration and
provenance, several processes; outputs are handed in (:mod:`jaxik.runs._outputs`)."""
