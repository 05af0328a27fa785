"""Estimation: the EKF kernel, its settings and the per-drive estimator. Pure, no I/O."""
