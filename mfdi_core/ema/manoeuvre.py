"""Diagnostic manoeuvres: named, versioned position-command profiles (the one home).

Contract 3 (docs/contracts.md §3): an encoding map records the manoeuvre key (``name@version``) and
output rate it was built for. Changing a registered profile's shape requires a new version.

Registered entries:

* ``default@1`` — docs/models.md §5 [A]: θcmd = 0 for t < 0.02 s, then a 5° step; from
  t = 0.25 s add 3° · sin(2π · 2 Hz · (t − 0.25)); 0.6 s at 2 kHz output (1200 samples).
* ``chirp@1`` — [A]: 2° step at 0.02 s, then from 0.1 s add a 2° linear chirp 1 → 6 Hz
  (peak surface rate ≈ 75 °/s, below the ≈ 115 °/s ω_ref limit); 1.0 s at 2 kHz.
* ``step@1`` — [A]: the 5° step of ``default`` held for 0.6 s (settling and hold checks).

Output sample i is the box average over [i/f, (i+1)/f); :meth:`Manoeuvre.time_grid` returns
the interval centres (i + ½)/f.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

_KINDS = ("step_sine", "chirp")


@dataclass(frozen=True)
class Manoeuvre:
    """A position-command profile θcmd(t) [rad] with its duration and output sample rate.

    ``kind`` selects the shape; ``shape`` holds its parameters as (name, value) pairs (degrees,
    seconds, hertz), kept as a tuple so the manoeuvre is hashable and picklable.
    """

    name: str
    version: int
    duration_s: float
    output_rate_hz: float
    kind: str
    shape: tuple[tuple[str, float], ...]
    description: str = ""

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ValueError(f"manoeuvre kind must be one of {_KINDS}, got {self.kind!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"manoeuvre duration_s must be > 0, got {self.duration_s!r}")
        if not (math.isfinite(self.output_rate_hz) and self.output_rate_hz > 0):
            raise ValueError(f"manoeuvre output_rate_hz must be > 0, got {self.output_rate_hz!r}")
        n = self.duration_s * self.output_rate_hz
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise ValueError("manoeuvre duration_s × output_rate_hz must be an integer, "
                             f"got {n!r}")

    @property
    def key(self) -> str:
        """``name@version``, e.g. ``"default@1"``."""
        return f"{self.name}@{self.version}"

    @property
    def n_samples(self) -> int:
        """Number of output samples (duration × output rate)."""
        return int(round(self.duration_s * self.output_rate_hz))

    @property
    def sample_interval_s(self) -> float:
        """Output sample interval 1/f [s]."""
        return 1.0 / self.output_rate_hz

    def param(self, name: str) -> float:
        """Value of a shape parameter."""
        for k, v in self.shape:
            if k == name:
                return float(v)
        raise KeyError(name)

    def time_grid(self) -> np.ndarray:
        """Output sample times [s]: centres (i + ½)/f of the averaging boxes, length n_samples."""
        return (np.arange(self.n_samples, dtype=np.float64) + 0.5) / self.output_rate_hz

    def command(self, t: np.ndarray | float) -> np.ndarray | float:
        """Position command θcmd(t) [rad] (vectorised)."""
        tt = np.asarray(t, dtype=np.float64)
        deg = math.pi / 180.0
        if self.kind == "step_sine":
            t0, a0 = self.param("step_time_s"), self.param("step_deg")
            t1, a1, f1 = (self.param("sine_start_s"), self.param("sine_deg"),
                          self.param("sine_hz"))
            out = np.where(tt >= t0, a0 * deg, 0.0)
            out = out + np.where(tt >= t1, a1 * deg * np.sin(2 * np.pi * f1 * (tt - t1)), 0.0)
        else:  # chirp: θ = A sin(2π (f0 τ + (f1 − f0) τ² / (2 T))), τ = t − t1
            t0, a0 = self.param("step_time_s"), self.param("step_deg")
            t1, a1 = self.param("chirp_start_s"), self.param("chirp_deg")
            f0, f1 = self.param("f0_hz"), self.param("f1_hz")
            span = self.duration_s - t1
            tau = np.maximum(tt - t1, 0.0)
            phase = 2 * np.pi * (f0 * tau + (f1 - f0) * tau * tau / (2.0 * span))
            out = np.where(tt >= t0, a0 * deg, 0.0) + np.where(tt >= t1, a1 * deg * np.sin(phase),
                                                               0.0)
        return float(out) if np.ndim(out) == 0 else out


_REGISTRY: dict[str, Manoeuvre] = {}


def register_manoeuvre(m: Manoeuvre) -> None:
    """Add a manoeuvre to the registry (a key may be registered once)."""
    if m.key in _REGISTRY:
        raise ValueError(f"manoeuvre {m.key!r} is already registered")
    _REGISTRY[m.key] = m


register_manoeuvre(Manoeuvre(
    name="default", version=1, duration_s=0.6, output_rate_hz=2000.0, kind="step_sine",
    shape=(("step_time_s", 0.02), ("step_deg", 5.0), ("sine_start_s", 0.25), ("sine_deg", 3.0),
           ("sine_hz", 2.0)),
    description="docs/models.md §5: 5° step at 0.02 s, +3° 2 Hz sine from 0.25 s, 0.6 s, "
                "2 kHz [A]"))
register_manoeuvre(Manoeuvre(
    name="chirp", version=1, duration_s=1.0, output_rate_hz=2000.0, kind="chirp",
    shape=(("step_time_s", 0.02), ("step_deg", 2.0), ("chirp_start_s", 0.1), ("chirp_deg", 2.0),
           ("f0_hz", 1.0), ("f1_hz", 6.0)),
    description="2° step at 0.02 s, then 2° linear chirp 1→6 Hz from 0.1 s, 1 s, 2 kHz [A]"))
register_manoeuvre(Manoeuvre(
    name="step", version=1, duration_s=0.6, output_rate_hz=2000.0, kind="step_sine",
    shape=(("step_time_s", 0.02), ("step_deg", 5.0), ("sine_start_s", 1e9), ("sine_deg", 0.0),
           ("sine_hz", 0.0)),
    description="the 5° step of 'default' held for 0.6 s (settling checks) [A]"))


def list_manoeuvres() -> list[str]:
    """Registered manoeuvre keys (``name@version``), sorted."""
    return sorted(_REGISTRY)


def get_manoeuvre(name_or_key: str | Manoeuvre) -> Manoeuvre:
    """Look up ``"default"`` (latest version) or ``"default@1"``; unknown → ValueError."""
    if isinstance(name_or_key, Manoeuvre):
        return name_or_key
    if not isinstance(name_or_key, str):
        raise ValueError(f"manoeuvre must be a name or key string, got {name_or_key!r}; "
                         f"known: {list_manoeuvres()}")
    if name_or_key in _REGISTRY:
        return _REGISTRY[name_or_key]
    versions = [m for m in _REGISTRY.values() if m.name == name_or_key]
    if versions:
        return max(versions, key=lambda m: m.version)
    raise ValueError(f"unknown manoeuvre {name_or_key!r}; known: {list_manoeuvres()}")


@lru_cache(maxsize=8)
def command_samples(m: Manoeuvre, dt: float, n_steps: int) -> np.ndarray:
    """θcmd at the integration instants n·dt, n = 0 … n_steps − 1 (cached, read-only)."""
    out = np.ascontiguousarray(m.command(np.arange(n_steps, dtype=np.float64) * dt),
                               dtype=np.float64)
    out.setflags(write=False)
    return out
