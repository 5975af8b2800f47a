"""Capture: the run engine and its plan of steps, the capture daemon, the journal, waypoints and the calibration run."""
