"""The monitored signal (contract 2) and sensor-side helpers, numpy versions.

The compiled kernels compute the same quantities step by step; these functions are the
reference forms used by tests, plots and other rooms:

    I(t) = ½ (|iA| + |iB| + |iC|) · sign(Tm)           (target paper; docs/models.md §1, §3.4)

box-averaged over each output sample interval (docs/models.md §3.4: the tens-of-kHz hysteresis
ripple would alias on plain decimation).
"""
from __future__ import annotations

import numpy as np


def monitored_current(phase_currents: np.ndarray, motor_torque: np.ndarray) -> np.ndarray:
    """I = ½ (|iA| + |iB| + |iC|) sign(Tm) for phase currents of shape (n, 3) and Tm (n,)."""
    ph = np.asarray(phase_currents, dtype=np.float64)
    if ph.ndim != 2 or ph.shape[1] != 3:
        raise ValueError(f"phase_currents must have shape (n, 3), got {ph.shape}")
    return 0.5 * np.abs(ph).sum(axis=1) * np.sign(np.asarray(motor_torque, dtype=np.float64))


def box_average(x: np.ndarray, samples_per_box: int) -> np.ndarray:
    """Mean of consecutive blocks of ``samples_per_box`` values along axis 0 (drops no data:
    the length must be a multiple of the block)."""
    arr = np.asarray(x, dtype=np.float64)
    m = int(samples_per_box)
    if m < 1 or arr.shape[0] % m:
        raise ValueError(f"box_average: length {arr.shape[0]} is not a multiple of {m}")
    return arr.reshape((arr.shape[0] // m, m) + arr.shape[1:]).mean(axis=1)


def add_sensor_noise(x: np.ndarray, noise_std: float, rng: np.random.Generator) -> np.ndarray:
    """Return ``x`` plus i.i.d. Gaussian noise N(0, noise_std²) [A] (a current-sensor model)."""
    if noise_std == 0.0:
        return np.array(x, dtype=np.float64, copy=True)
    return np.asarray(x, dtype=np.float64) + rng.normal(0.0, noise_std, size=np.shape(x))


def rms(x: np.ndarray) -> float:
    """Root mean square of an array."""
    a = np.asarray(x, dtype=np.float64)
    return float(np.sqrt(np.mean(a * a)))
