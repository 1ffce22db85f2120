"""The core layer: the parameter schema and classes, kinematics, indicators, the program a method
emits, and the method registry (which knows no method). Imports nothing else of jaxik."""
