"""Multi-channel encoding map: selected samples of I and of the phase currents.

The paper's :class:`~mfdi_core.compression.encoder.EncodingMap` keeps samples of the monitored
current I only. ``ChannelMap`` keeps, per channel (``current``, ``phase_a``, ``phase_b``,
``phase_c``; :mod:`.channels`), a sorted set of sample indices of one manoeuvre's 2 kHz grid,
and observes the concatenation, channel by channel in canonical order, of the signal values at
those samples (``docs/identifiability.md`` §7: the phases carry what I throws away).
``EncodingMap`` is unchanged and stays the paper's I-only mode.

Selectors (``selector=``):

* ``"fisher"`` — greedy D-optimal choice of ``n_points`` values among all samples of all the
  map's channels (:mod:`.fisher`), from Jacobians of the expected signal at scaled-LHS training
  faults (:class:`~mfdi_core.compression.jacobians.JacobianSet`) and the noise sd of each value
  (:class:`mfdi_core.ema.noise_model.NoiseModel`). The number of values per channel is
  whatever the information says.
* ``"dmd-som"``, ``"qdeim"``, ``"uniform"`` — the I-only selectors applied channel by channel to
  per-channel snapshot databases (:func:`~mfdi_core.compression.channels.build_channel_databases`),
  ``n_points`` split evenly (the first channels get the remainder) [A].
* ``"full"`` (:meth:`ChannelMap.full`) — every sample: the full-signal reference.

Online use: ``observe(result)`` (a ``SimulationResult``) and ``transform_channels(current=…,
phase_a=…, phase_b=…, manoeuvre=…)`` (raw arrays, as a compression node receives them) return
the same values; ``value_channels`` gives the noise class of each value (``current`` /
``phase``), so the identifiability tools and the diagnosis can treat a ``ChannelMap`` like any
observation. Signals of the wrong length, of another manoeuvre or sample rate, non-finite
values, a missing channel the map needs and unknown channel names raise ``ValueError`` saying
what differs.

File format [A] (``format = "mfdi-channel-map"``, ``format_version = 1``): one UTF-8 JSON
document, byte-for-byte deterministic (sorted keys, no timings): a ``definition`` (manoeuvre,
rate, length, channels, ``sample_indices`` per channel, selector config, training provenance,
EMA parameter hash and model version) whose SHA-256 gives ``map_id``; ``diagnostics`` (e.g.
the greedy order and log-det trace of the Fisher selector); a ``checksum`` over both, so that an
edited or corrupt file is refused; ``provenance`` (library versions). The format differs from
``mfdi-encoding-map`` on purpose: ``EncodingMap.load`` of a channel-map file raises a
``ValueError`` naming :meth:`ChannelMap.load` (it does not dispatch: an ``EncodingMap`` has a
one-signal ``transform`` that a multi-channel map cannot honour); :func:`load_map` reads
either kind.
"""
from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import scipy

from mfdi_core import __version__
from mfdi_core.compression.channels import (
    CHANNELS,
    DEFAULT_CHANNELS,
    channel_kind,
    channel_signal,
    manoeuvre_key,
    parse_channels,
)
from mfdi_core.compression.database import FaultDatabase, model_identity
from mfdi_core.compression.encoder import DEFAULT_N_POINTS, SELECTORS, EncodingMap
from mfdi_core.compression.fisher import DEFAULT_EPS, greedy_d_optimal

CHANNEL_MAP_FORMAT = "mfdi-channel-map"
CHANNEL_MAP_FORMAT_VERSION = 1
#: Selectors of a channel map: the D-optimal one and the I-only ones applied per channel.
CHANNEL_SELECTORS: tuple[str, ...] = ("fisher", *SELECTORS)


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _hash(obj: Any) -> str:
    return hashlib.sha256(_canonical(obj)).hexdigest()


def split_points(n_points: int, n_channels: int) -> list[int]:
    """Even split of ``n_points`` over channels (the first ``n_points % n_channels`` get +1)."""
    q, r = divmod(int(n_points), int(n_channels))
    return [q + (1 if i < r else 0) for i in range(int(n_channels))]


class ChannelMap:
    """Selected samples of several channels of one manoeuvre's signals (see module doc).

    ``ChannelMap(selector, n_points, channels=…, eps=…, noise=…, options=…).fit(training)``
    with ``training`` a :class:`~mfdi_core.compression.jacobians.JacobianSet` (``fisher``) or a
    mapping channel → :class:`~mfdi_core.compression.database.FaultDatabase` (the others);
    ``options`` are passed to the per-channel ``EncodingMap`` (e.g. ``energy``).
    """

    def __init__(self, selector: str = "fisher", n_points: int = DEFAULT_N_POINTS, *,
                 channels: str | Sequence[str] = DEFAULT_CHANNELS, eps: float = DEFAULT_EPS,
                 noise: Any = None, options: Mapping[str, Any] | None = None) -> None:
        if selector not in (*CHANNEL_SELECTORS, "full"):
            raise ValueError(f"selector must be one of {CHANNEL_SELECTORS}, got {selector!r}")
        chans = parse_channels(channels)
        if int(n_points) < 1:
            raise ValueError(f"n_points must be >= 1, got {n_points}")
        if selector in SELECTORS and int(n_points) < len(chans):
            raise ValueError(f"n_points = {n_points} is fewer than one point per channel "
                             f"({len(chans)} channels)")
        if not np.isfinite(eps) or eps <= 0:
            raise ValueError(f"eps must be a finite number > 0, got {eps!r}")
        self.config: dict[str, Any] = {"selector": selector, "n_points": int(n_points),
                                       "channels": list(chans)}
        if selector == "fisher":
            self.config.update(eps=float(eps), criterion="logdet-mean-fisher")
            self._noise = noise
        elif selector in SELECTORS:
            self.config["options"] = dict(sorted((options or {}).items()))
        self._definition: dict[str, Any] | None = None
        self._idx: dict[str, np.ndarray] = {}
        self._map_id: str | None = None
        self.diagnostics: dict[str, Any] = {}

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def full(cls, manoeuvre: str = "default", channels: str | Sequence[str] = DEFAULT_CHANNELS
             ) -> ChannelMap:
        """The map keeping every sample of ``channels`` (the full-signal reference)."""
        from mfdi_core.ema.manoeuvre import get_manoeuvre

        man = get_manoeuvre(manoeuvre)
        chans = parse_channels(channels)
        n_e = int(man.n_samples)
        m = cls("full", n_e * len(chans), channels=chans)
        phash, version = model_identity()
        m._set({c: np.arange(n_e, dtype=np.int64) for c in chans}, man.key,
               float(man.output_rate_hz), n_e, {"kind": "none"}, phash, version, {})
        return m

    def _set(self, idx: Mapping[str, np.ndarray], manoeuvre: str, rate: float, n_e: int,
             training: dict[str, Any], phash: str, version: str, extra: dict[str, Any]) -> None:
        chans = tuple(self.config["channels"])
        self._idx = {c: np.asarray(idx.get(c, ()), dtype=np.int64) for c in chans}
        self._definition = {
            "manoeuvre": manoeuvre, "sample_rate_hz": float(rate), "n_samples": int(n_e),
            "channels": list(chans), "config": dict(self.config),
            "sample_indices": {c: [int(i) for i in self._idx[c]] for c in chans},
            "training": training, "parameter_hash": phash, "model_version": version,
            **extra,
        }
        self._map_id = _hash(self._definition)[:16]

    def fit(self, training: Any) -> ChannelMap:
        """Select the samples from training data (module doc); returns ``self``."""
        sel = self.config["selector"]
        if sel == "fisher":
            return self._fit_fisher(training)
        if sel in SELECTORS:
            return self._fit_per_channel(training)
        raise ValueError("the 'full' map is built by ChannelMap.full, not fitted")

    def _fit_fisher(self, jset: Any) -> ChannelMap:
        from mfdi_core.compression.jacobians import JacobianSet
        from mfdi_core.ema.noise_model import NoiseModel

        if not isinstance(jset, JacobianSet):
            raise TypeError(f"the fisher selector is fitted on a JacobianSet, got "
                            f"{type(jset).__name__}")
        chans = tuple(self.config["channels"])
        sub = jset.select(chans)
        noise = NoiseModel() if self._noise is None else self._noise
        kinds = [channel_kind(c) for c in chans for _ in range(sub.n_samples)]
        sd = noise.value_sd(kinds)
        n_p = self.config["n_points"]
        if n_p > len(kinds):
            raise ValueError(f"n_points = {n_p} exceeds the {len(kinds)} values of "
                             f"{len(chans)} channels × {sub.n_samples} samples")
        g = greedy_d_optimal(sub.J, sd, n_p, eps=self.config["eps"])
        n_e = sub.n_samples
        idx = {c: np.sort(g.order[(g.order >= i * n_e) & (g.order < (i + 1) * n_e)] - i * n_e)
               for i, c in enumerate(chans)}
        self.config["noise"] = noise.to_dict()
        from mfdi_core.ema.manoeuvre import get_manoeuvre

        man = get_manoeuvre(sub.manoeuvre)
        self._set(idx, sub.manoeuvre, float(man.output_rate_hz), n_e, sub.provenance(),
                  sub.parameter_hash, sub.model_version, {})
        self.diagnostics = {
            "points_per_channel": {c: int(len(idx[c])) for c in chans},
            "logdet": float(g.logdet[-1]), "logdet_empty": g.logdet0, "eps_absolute": g.eps,
            "greedy_order": [int(i) for i in g.order],
            "logdet_trace": [float(v) for v in g.logdet],
        }
        return self

    def _fit_per_channel(self, databases: Mapping[str, FaultDatabase]) -> ChannelMap:
        if not isinstance(databases, Mapping):
            raise TypeError(f"the {self.config['selector']} selector of a channel map is fitted "
                            f"on a mapping channel -> FaultDatabase, got "
                            f"{type(databases).__name__}")
        chans = tuple(self.config["channels"])
        missing = [c for c in chans if c not in databases]
        if missing:
            raise ValueError(f"no fault database for channel(s) {', '.join(missing)}")
        ref = databases[chans[0]]
        for c in chans:
            db = databases[c]
            if not isinstance(db, FaultDatabase):
                raise TypeError(f"database of channel {c} is a {type(db).__name__}")
            if (db.manoeuvre != ref.manoeuvre or db.n_e != ref.n_e
                    or not np.array_equal(db.K, ref.K)):
                raise ValueError(f"the database of channel {c} is not of the same design / "
                                 f"manoeuvre as that of {chans[0]}")
        idx, per = {}, {}
        counts = split_points(self.config["n_points"], len(chans))
        for c, n_c in zip(chans, counts, strict=True):
            m = EncodingMap(self.config["selector"], n_c, **self.config["options"]).fit(
                databases[c])
            idx[c] = m.sample_indices
            per[c] = {"map_id": m.map_id, "n_w": m.n_w, "n_points": m.n_points}
        training = {"kind": "fault-databases", "n_s": ref.n_s, "seed": ref.seed,
                    "fidelity": ref.fidelity, "sampler": ref.extra.get("sampler"),
                    "gamma": ref.extra.get("gamma")}
        self._set(idx, ref.manoeuvre, ref.sample_rate_hz, ref.n_e, training,
                  ref.parameter_hash, ref.model_version, {"per_channel": per})
        self.diagnostics = {"points_per_channel": {c: int(len(idx[c])) for c in chans}}
        return self

    # -- attributes ---------------------------------------------------------------------------
    def _fitted(self) -> dict[str, Any]:
        if self._definition is None:
            raise ValueError("ChannelMap is not fitted: call fit(training), ChannelMap.full or "
                             "ChannelMap.load")
        return self._definition

    @property
    def selector(self) -> str:
        return self.config["selector"]

    @property
    def channels(self) -> tuple[str, ...]:
        """The channels the map was built on (canonical order)."""
        return tuple(self.config["channels"])

    @property
    def used_channels(self) -> tuple[str, ...]:
        """The channels with at least one selected sample (those ``observe`` needs)."""
        self._fitted()
        return tuple(c for c in self.channels if len(self._idx[c]))

    @property
    def sample_indices(self) -> dict[str, np.ndarray]:
        """Selected sample indices per channel (int64, sorted, unique; copies)."""
        self._fitted()
        return {c: v.copy() for c, v in self._idx.items()}

    @property
    def n_points(self) -> int:
        """Number of observed values (all channels)."""
        self._fitted()
        return int(sum(len(v) for v in self._idx.values()))

    @property
    def value_sources(self) -> list[tuple[str, int]]:
        """``(channel, sample index)`` of every observed value, in order."""
        self._fitted()
        return [(c, int(i)) for c in self.channels for i in self._idx[c]]

    @property
    def value_channels(self) -> list[str]:
        """Noise class (``current`` / ``phase``) of every observed value, in order."""
        return [channel_kind(c) for c, _ in self.value_sources]

    @property
    def manoeuvre(self) -> str:
        return self._fitted()["manoeuvre"]

    @property
    def sample_rate_hz(self) -> float:
        return float(self._fitted()["sample_rate_hz"])

    @property
    def n_samples(self) -> int:
        """Length of each channel's signal the map accepts."""
        return int(self._fitted()["n_samples"])

    @property
    def map_id(self) -> str:
        """Content hash (16 hex digits of SHA-256) of the definition."""
        self._fitted()
        return self._map_id

    @property
    def params_hash(self) -> str:
        """Hash of the EMA parameters of the training runs (as ``SimulationResult.params_hash``)."""
        return self._fitted()["parameter_hash"]

    @property
    def model_version(self) -> str:
        return self._fitted()["model_version"]

    @property
    def definition(self) -> dict[str, Any]:
        """The hashed part of the map (a deep copy)."""
        return json.loads(json.dumps(self._fitted()))

    def rows_in(self, channels: Sequence[str]) -> np.ndarray:
        """Positions of the map's values in the concatenated full signal of ``channels``.

        E.g. ``J_full[m.rows_in(jset.channels)]`` is the Jacobian of the map's values.
        """
        chans = parse_channels(channels)
        missing = [c for c in self.used_channels if c not in chans]
        if missing:
            raise ValueError(f"map uses channel(s) {', '.join(missing)} not in {chans}")
        n_e = self.n_samples
        return np.array([chans.index(c) * n_e + i for c, i in self.value_sources],
                        dtype=np.int64)

    def __repr__(self) -> str:
        if self._definition is None:
            return f"ChannelMap(selector={self.selector!r}, unfitted)"
        per = ", ".join(f"{c}={len(self._idx[c])}" for c in self.channels)
        return (f"ChannelMap(map_id={self.map_id!r}, selector={self.selector!r}, "
                f"manoeuvre={self.manoeuvre!r}, n_points={self.n_points} ({per}))")

    # -- online use ---------------------------------------------------------------------------
    def _check_manoeuvre(self, manoeuvre: Any) -> None:
        key = manoeuvre_key(manoeuvre)
        if key != self.manoeuvre:
            raise ValueError(f"signal is from manoeuvre {key!r}, but channel map {self._map_id} "
                             f"was built for {self.manoeuvre!r}")

    def _check_signal(self, channel: str, a: np.ndarray) -> None:
        n_e = self.n_samples
        if a.ndim not in (1, 2) or a.shape[-1] != n_e:
            raise ValueError(f"channel {channel}: signal has shape {a.shape}, but channel map "
                             f"{self._map_id} expects {n_e} samples of manoeuvre "
                             f"{self.manoeuvre} at {self.sample_rate_hz:g} Hz")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a.reshape(-1, n_e)).all(axis=0))
            raise ValueError(f"channel {channel}: signal contains NaN/inf at samples "
                             f"{bad[:10].tolist()}")

    def transform_dict(self, signals: Mapping[str, Any], *, manoeuvre: Any = None,
                       sample_rate_hz: float | None = None) -> np.ndarray:
        """Values of raw signals given as ``{channel: array}`` (see ``transform_channels``)."""
        d = self._fitted()
        unknown = [c for c in signals if c not in CHANNELS]
        if unknown:
            raise ValueError(f"unknown channel(s) {', '.join(map(repr, unknown))}; choose from "
                             f"{', '.join(CHANNELS)}")
        if manoeuvre is not None:
            self._check_manoeuvre(manoeuvre)
        if sample_rate_hz is not None and not np.isclose(float(sample_rate_hz),
                                                         d["sample_rate_hz"], rtol=1e-9, atol=0):
            raise ValueError(f"signal sampled at {float(sample_rate_hz):g} Hz, but channel map "
                             f"{self._map_id} was built for {d['sample_rate_hz']:g} Hz "
                             f"({d['manoeuvre']})")
        arrays = {c: np.asarray(v, dtype=float) for c, v in signals.items() if v is not None}
        for c, a in arrays.items():
            self._check_signal(c, a)
        need = [c for c in self.used_channels if c not in arrays]
        if need:
            raise ValueError(f"channel map {self._map_id} needs channel(s) {', '.join(need)}, "
                             "which were not given")
        lead = {a.shape[:-1] for c, a in arrays.items() if c in self.used_channels}
        if len(lead) > 1:
            raise ValueError(f"channels have different batch shapes {sorted(lead)}")
        parts = [arrays[c][..., self._idx[c]] for c in self.used_channels]
        return np.concatenate(parts, axis=-1)

    def transform_channels(self, current: Any = None, phase_a: Any = None, phase_b: Any = None,
                           phase_c: Any = None, *, manoeuvre: Any = None,
                           sample_rate_hz: float | None = None) -> np.ndarray:
        """Values of raw signals (each ``(n_e,)``, or ``(n, n_e)`` for a batch).

        Channels the map does not use may be omitted (``None``); every given one must have the
        map's length. ``manoeuvre`` and ``sample_rate_hz``, when given, must be the map's.
        """
        signals = {"current": current, "phase_a": phase_a, "phase_b": phase_b,
                   "phase_c": phase_c}
        return self.transform_dict({c: v for c, v in signals.items() if v is not None},
                                   manoeuvre=manoeuvre, sample_rate_hz=sample_rate_hz)

    def observe(self, result: Any) -> np.ndarray:
        """Values of a ``SimulationResult`` (its manoeuvre must be the map's)."""
        self._fitted()
        self._check_manoeuvre(getattr(result, "manoeuvre", None))
        return self.transform_dict({c: channel_signal(result, c) for c in self.used_channels})

    def transform(self, signal: Any, *, manoeuvre: Any = None,
                  sample_rate_hz: float | None = None) -> np.ndarray:
        """``transform_channels(current=signal)`` for a map that uses I only (EncodingMap style)."""
        if self.used_channels != ("current",):
            raise ValueError(f"channel map {self.map_id} uses channels "
                             f"{', '.join(self.used_channels)}: call transform_channels(current="
                             "…, phase_a=…, …) or observe(result)")
        return self.transform_channels(current=signal, manoeuvre=manoeuvre,
                                       sample_rate_hz=sample_rate_hz)

    # -- persistence -------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = self._fitted()
        body = {"definition": d, "diagnostics": self.diagnostics}
        return {"format": CHANNEL_MAP_FORMAT, "format_version": CHANNEL_MAP_FORMAT_VERSION,
                "map_id": self._map_id, **body, "checksum": _hash(body),
                "provenance": {"mfdi": __version__, "numpy": np.__version__,
                               "scipy": scipy.__version__}}

    def save(self, path: str | os.PathLike) -> Path:
        """Write the map as JSON (atomic; deterministic bytes); returns the path."""
        path = Path(path)
        text = json.dumps(self.to_dict(), sort_keys=True, indent=1, allow_nan=False) + "\n"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".tmp{os.getpid()}")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        return path

    @classmethod
    def from_dict(cls, doc: Any, source: str = "channel map") -> ChannelMap:
        """Rebuild from :meth:`to_dict` output, verifying format, version, checksum, map_id."""
        fmt = doc.get("format") if isinstance(doc, dict) else None
        if fmt != CHANNEL_MAP_FORMAT:
            hint = (" (an I-only encoding map: load it with EncodingMap.load or load_map)"
                    if fmt == "mfdi-encoding-map" else "")
            raise ValueError(f"{source}: not an mfdi channel map (format tag {fmt!r}){hint}")
        if doc.get("format_version") != CHANNEL_MAP_FORMAT_VERSION:
            raise ValueError(f"{source}: unsupported channel-map format version "
                             f"{doc.get('format_version')!r} (this mfdi reads "
                             f"{CHANNEL_MAP_FORMAT_VERSION})")
        try:
            body = {"definition": doc["definition"], "diagnostics": doc["diagnostics"]}
            if _hash(body) != doc["checksum"]:
                raise ValueError("checksum mismatch: the file is corrupt or was edited")
            d = body["definition"]
            if _hash(d)[:16] != doc["map_id"]:
                raise ValueError("map_id does not match the definition")
            cfg = d["config"]
            m = cls(cfg["selector"], cfg["n_points"], channels=cfg["channels"],
                    eps=cfg.get("eps", DEFAULT_EPS), options=cfg.get("options"))
            m.config = dict(cfg)
            n_e = int(d["n_samples"])
            if list(d["channels"]) != list(m.channels) or set(d["sample_indices"]) != set(
                    m.channels):
                raise ValueError("channels do not match the sample indices")
            idx = {c: np.asarray(d["sample_indices"][c], dtype=np.int64) for c in m.channels}
            for c, v in idx.items():
                if v.ndim != 1 or (len(v) and (v.min() < 0 or v.max() >= n_e
                                               or (np.diff(v) <= 0).any())):
                    raise ValueError(f"sample_indices of {c} must be sorted, unique and within "
                                     "the signal")
            if sum(len(v) for v in idx.values()) == 0:
                raise ValueError("the map selects no sample")
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise ValueError(f"{source}: corrupt channel map ({type(exc).__name__}: {exc})") \
                from None
        m._definition, m.diagnostics, m._idx, m._map_id = d, body["diagnostics"], idx, \
            doc["map_id"]
        return m

    @classmethod
    def load(cls, path: str | os.PathLike) -> ChannelMap:
        """Read a map written by :meth:`save`; a corrupt or foreign file raises ``ValueError``."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such channel map file")
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: corrupt channel map (not valid JSON: {exc})") from None
        return cls.from_dict(doc, source=str(path))


def load_map(path: str | os.PathLike) -> EncodingMap | ChannelMap:
    """Read either kind of map file: an I-only ``EncodingMap`` or a ``ChannelMap``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such map file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: corrupt map (not valid JSON: {exc})") from None
    if isinstance(doc, dict) and doc.get("format") == CHANNEL_MAP_FORMAT:
        return ChannelMap.from_dict(doc, source=str(path))
    return EncodingMap.from_dict(doc, source=str(path))
