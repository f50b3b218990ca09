"""Signal channels of a multi-channel encoding map: I and the phase currents of a simulation.

The HF model outputs the monitored current ``I`` (``SimulationResult.current``) and the three
phase currents (``SimulationResult.phase_currents[:, 0:3]``); ``docs/identifiability.md`` §7
shows that the phases carry information about the short circuits and backlash that ``I``
throws away. This module is the one place that knows how to read a channel from a run:

* :data:`CHANNELS` — the channel names, in canonical order (``current``, ``phase_a``,
  ``phase_b``, ``phase_c``); :func:`parse_channels` validates and orders a list of them.
* :func:`channel_kind` — ``"current"`` or ``"phase"``: the noise class of a channel (what
  :meth:`mfdi_core.ema.noise_model.NoiseModel.value_sd` needs).
* :func:`channel_signal` — one channel of a ``SimulationResult``.
* :class:`FullSignal` — the observation "every sample of these channels" (the full-signal
  reference of the CRLB comparison, and what the Jacobians of the Fisher selector are taken
  of); it has the ``observe`` / ``value_channels`` / ``n_points`` / ``manoeuvre`` protocol of
  the identifiability tools.
* :func:`build_channel_databases` — HF snapshot databases of several channels over the same
  scaled-LHS design as :func:`~mfdi_core.compression.database.build_database` (one
  :class:`~mfdi_core.compression.database.FaultDatabase` per channel), for fitting the
  DMD–SOM / Q-DEIM / uniform selectors channel by channel.
"""
from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.compression.database import FaultDatabase, model_identity
from mfdi_core.sampling import DEFAULT_GAMMA, scaled_lhs

#: Channel names in canonical order.
CHANNELS: tuple[str, ...] = ("current", "phase_a", "phase_b", "phase_c")
#: The default channels of a multi-channel map: I and two phases (the three phases sum to zero
#: through the floating neutral, so the third adds little; ``docs/identifiability.md`` §7).
DEFAULT_CHANNELS: tuple[str, ...] = ("current", "phase_a", "phase_b")


def parse_channels(channels: str | Sequence[str]) -> tuple[str, ...]:
    """Validate channel names (a sequence or a comma-separated string); canonical order.

    Raises ``ValueError`` naming an unknown or repeated channel, or an empty list.
    """
    items = channels.split(",") if isinstance(channels, str) else list(channels)
    items = [str(c).strip() for c in items]
    if not items or any(not c for c in items):
        raise ValueError(f"channels: empty channel name in {channels!r}; choose from "
                         f"{', '.join(CHANNELS)}")
    bad = [c for c in items if c not in CHANNELS]
    if bad:
        raise ValueError(f"unknown channel(s) {', '.join(map(repr, bad))}; choose from "
                         f"{', '.join(CHANNELS)}")
    dup = sorted({c for c in items if items.count(c) > 1})
    if dup:
        raise ValueError(f"channel(s) given more than once: {', '.join(dup)}")
    return tuple(c for c in CHANNELS if c in items)


def channel_kind(channel: str) -> str:
    """Noise class of a channel: ``"current"`` for I, ``"phase"`` for a phase current."""
    if channel not in CHANNELS:
        raise ValueError(f"unknown channel {channel!r}; choose from {', '.join(CHANNELS)}")
    return "current" if channel == "current" else "phase"


def channel_signal(result: Any, channel: str) -> np.ndarray:
    """Channel ``channel`` of a ``SimulationResult`` as a float array (copy).

    Raises ``ValueError`` for an unknown channel or a phase channel of a run without phase
    currents (the LF model).
    """
    if channel == "current":
        return np.array(result.current, dtype=float)
    if channel not in CHANNELS:
        raise ValueError(f"unknown channel {channel!r}; choose from {', '.join(CHANNELS)}")
    phases = getattr(result, "phase_currents", None)
    if phases is None:
        raise ValueError(f"channel {channel} needs phase currents, but the "
                         f"{getattr(result, 'fidelity', '?')} run has none (the LF model does "
                         "not produce them)")
    return np.array(np.asarray(phases)[:, "abc".index(channel[-1])], dtype=float)


def manoeuvre_key(manoeuvre: Any) -> str:
    """Key (``name@version``) of a manoeuvre given as a key, a registered name or an object."""
    key = getattr(manoeuvre, "key", manoeuvre)
    if not isinstance(key, str) or not key:
        raise ValueError(f"manoeuvre must be a key string or a Manoeuvre, got {manoeuvre!r}")
    if "@" not in key:
        try:
            from mfdi_core.ema.manoeuvre import get_manoeuvre

            key = get_manoeuvre(key).key
        except Exception:  # unknown name: compare as given
            pass
    return key


@dataclass(frozen=True)
class FullSignal:
    """Every sample of some channels of one manoeuvre, concatenated in channel order.

    Stands where an encoding map stands in :mod:`mfdi_core.fdi.identifiability` (``observe``,
    ``value_channels``, ``n_points``, ``manoeuvre``, ``map_id``).
    """

    channels: tuple[str, ...]
    manoeuvre: str
    n_samples: int

    @classmethod
    def of(cls, manoeuvre: str = "default", channels: str | Sequence[str] = DEFAULT_CHANNELS
           ) -> FullSignal:
        """The full signal of a registered manoeuvre (sample count from its definition)."""
        from mfdi_core.ema.manoeuvre import get_manoeuvre

        man = get_manoeuvre(manoeuvre)
        return cls(channels=parse_channels(channels), manoeuvre=man.key,
                   n_samples=int(man.n_samples))

    @property
    def map_id(self) -> str:
        return "full:" + "+".join(self.channels)

    @property
    def n_points(self) -> int:
        return self.n_samples * len(self.channels)

    @property
    def value_channels(self) -> list[str]:
        return [channel_kind(c) for c in self.channels for _ in range(self.n_samples)]

    def rows(self, channel: str) -> slice:
        """The slice of the observed vector that holds ``channel``."""
        i = self.channels.index(channel)
        return slice(i * self.n_samples, (i + 1) * self.n_samples)

    def observe(self, result: Any) -> np.ndarray:
        if getattr(result, "manoeuvre", self.manoeuvre) != self.manoeuvre:
            raise ValueError(f"run is of manoeuvre {result.manoeuvre!r}, the observation is of "
                             f"{self.manoeuvre!r}")
        parts = [channel_signal(result, c) for c in self.channels]
        for c, p in zip(self.channels, parts, strict=True):
            if p.shape != (self.n_samples,):
                raise ValueError(f"channel {c} has {p.shape} samples, expected "
                                 f"({self.n_samples},) on {self.manoeuvre}")
        return np.concatenate(parts)


# -- per-channel snapshot databases (for the DMD–SOM / Q-DEIM / uniform selectors) ----------------
CHANNEL_DB_FORMAT = "mfdi-channel-databases"


def build_channel_databases(manoeuvre: str = "default", n_samples: int = 100, seed: int = 0,
                            channels: str | Sequence[str] = DEFAULT_CHANNELS,
                            workers: int | None = None, path: str | os.PathLike | None = None,
                            *, gamma: float = DEFAULT_GAMMA, params: Any = None
                            ) -> dict[str, FaultDatabase]:
    """HF snapshot databases of ``channels`` over ``scaled_lhs(n_samples, seed, gamma)``.

    The design and the runs (realisation 0) are those of ``build_database``, so the
    ``current`` database equals it column for column. With ``path`` (``.npz``) the signals are
    kept and reused when the settings match (a file built with other settings is an error).
    ``params`` (``EMAParameters``, default nominal): the unit simulated (its hash recorded).
    """
    from mfdi_core.ema import simulate_batch
    from mfdi_core.ema.manoeuvre import get_manoeuvre

    chans = parse_channels(channels)
    man = get_manoeuvre(manoeuvre)
    K = scaled_lhs(int(n_samples), seed=seed, gamma=gamma)
    x = np.asarray(man.time_grid(), dtype=float)
    phash, version = model_identity(params)
    meta = {"format": CHANNEL_DB_FORMAT, "manoeuvre": man.key, "n_s": int(n_samples),
            "seed": seed, "gamma": float(gamma), "parameter_hash": phash,
            "model_version": version, "channels": list(CHANNELS)}
    Y: dict[str, np.ndarray] | None = None
    p = Path(path) if path is not None else None
    if p is not None and p.exists():
        with np.load(p, allow_pickle=False) as z:
            old = json.loads(str(z["metadata"]))
            if old != meta or not np.array_equal(z["K"], K):
                raise ValueError(f"{p}: channel databases were built with other settings; "
                                 "remove the file or choose another path")
            Y = {c: np.array(z[c]) for c in CHANNELS}
    if Y is None:
        runs = simulate_batch(K, fidelity="hf", manoeuvre=man, params=params, workers=workers)
        Y = {c: np.column_stack([channel_signal(r, c) for r in runs]) for c in CHANNELS}
        if p is not None:
            p.parent.mkdir(parents=True, exist_ok=True)
            tmp = p.with_name(p.name + f".tmp{os.getpid()}")
            with open(tmp, "wb") as fh:
                np.savez(fh, K=K, metadata=np.array(json.dumps(meta, sort_keys=True)), **Y)
            os.replace(tmp, p)
    from mfdi_core import __version__

    extra = {"sampler": "scaled_lhs", "gamma": float(gamma), "mfdi_version": __version__}
    out = {}
    for c in chans:
        out[c] = FaultDatabase(K=K, Y=Y[c], x=x, manoeuvre=man.key,
                               sample_rate_hz=float(man.output_rate_hz), parameter_hash=phash,
                               model_version=version, fidelity="hf", seed=seed,
                               extra=dict(extra) if c == "current" else {**extra, "channel": c})
    return out
