"""The length units a mesh file may be in (standard library only: the command line builds its options from them)."""

__all__ = ["UNITS"]

#: Length of one unit in mm.
UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 0.001, "in": 25.4}
