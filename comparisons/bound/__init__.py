"""Bounding the spring model's sensor error against the FEM reference.

configs: the operating envelope in named families, and the seeded calibration/withheld split.
quantities: per-sensor quantities of a solved spring model, named as the FEM reports them.
metrics: error statistics per quantity and sensor class.
calibrate: fit of the spring model's free parameters to a reference on calibration configs.
"""
