"""The batch smoother: problem and solve, data snooping, strobed starts, whole-take output passes."""
