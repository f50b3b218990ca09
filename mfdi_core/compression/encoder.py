"""The encoding map: which samples ``x̂`` of a manoeuvre's signal the onboard FDI keeps.

``EncodingMap`` is fitted once, offline, on a :class:`~mfdi_core.compression.FaultDatabase`
(sklearn style: hyperparameters in the constructor, ``fit(database)`` learns the sample indices)
and is then a versioned artefact: ``transform(signal)`` returns ``ŷ = y(x̂)``, the values at the
selected samples, which both the measurement and every model evaluation go through.

Selectors (``selector=``):

* ``"dmd-som"`` (default; the paper, Di Fiore–Berri–Mainini §III.A): stage 1 DMD over the
  snapshot matrix gives ``n_w`` dynamic modes (:mod:`.dmd`); stage 2 trains a SOM on the table
  ``T = [α·x̃, ṽ_1, …, ṽ_nw]`` (eq. 5) and keeps one sample per neuron (:mod:`.som`).
* ``"qdeim"``: pivoted QR on the POD basis (Drmač & Gugercin 2016), same number of points.
* ``"uniform"``: evenly spaced samples, same number of points.

Project choices [A] (``docs/compression.md``; recorded in the map and pinned by tests):

* **Sizes**: ``n_points = 40`` samples (of 1200 for ``default@1``: compression 30×) and the
  energy threshold ``0.95`` for ``n_w`` (:data:`~mfdi_core.compression.dmd.DEFAULT_ENERGY`). On
  the HF database of the ``ema-1`` model the centred spectrum gives ``n_w = 4``; thresholds
  ≥ 0.999 keep the incoherent tail (PWM ripple) and ``n_w`` approaches ``n_s``, which defeats
  the paper's ``n_w ≪ n_s``.

* **Scaling of x against the modes**: every column of ``T`` is standardised,
  ``x̃ = (x − mean x)/std x`` and ``ṽ_l = (v_l − mean v_l)/std v_l``, and ``x̃`` is weighted by
  ``α`` (default 1: time is one feature among ``n_w + 1``). Unscaled, the time coordinate swamps
  modes of magnitude ``O(1/√n_e)`` and the SOM degenerates into uniform time binning.
* **Centring**: the snapshots are mean-centred before the DMD (``center="mean"``): the fault
  information lives in ``Y − ȳ``; ``center="none"`` is the raw-snapshot variant.
* **Selection rule**: ``rule="maxvar"`` keeps, in each neuron's cluster ``M_c``, the sample of
  largest fault sensitivity ``σ²_i = Σ_{l≤r} s_l² U_il²`` (variance across the fault conditions
  at sample ``i`` of the rank-``r`` centred snapshots, ``Y − ȳ = U S Vᵀ``, ``r`` by the energy
  threshold); ``rule="prototype"`` keeps the member nearest the neuron weight.
* **Empty neurons** (a batch SOM can leave some): with ``fill="maxvar"`` they are replaced by the
  most sensitive unused samples at least ``n_e / (4 n_p)`` samples away from every kept one;
  the number filled is recorded (``diagnostics["n_filled"]``); ``fill="none"`` keeps fewer points.
* **Decoder** (diagnostics only): gappy POD ``y ≈ ȳ + U_r (U_r[x̂])⁺ (ŷ − ȳ[x̂])`` with the
  centred POD basis of rank ``min(r, n_p)``, stored in the map.

File format [A]: one UTF-8 JSON document (``format = "mfdi-encoding-map"``), portable and
byte-for-byte deterministic: a ``definition`` (manoeuvre, rate, length, selector, config,
``sample_indices``, database provenance) whose SHA-256 gives ``map_id``; ``diagnostics``; float
arrays as base64 of little-endian float64; a ``checksum`` over all of it so that a corrupt or
edited file is refused.
"""
from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import scipy

from mfdi_core import __version__
from mfdi_core.compression.baselines import gappy_reconstruct, qdeim_indices, uniform_indices
from mfdi_core.compression.channels import manoeuvre_key
from mfdi_core.compression.database import FaultDatabase
from mfdi_core.compression.dmd import DEFAULT_ENERGY, energy_rank, modal_basis, thin_svd
from mfdi_core.compression.som import batch_som, grid_shape, select_per_neuron

MAP_FORMAT = "mfdi-encoding-map"
MAP_FORMAT_VERSION = 1
SELECTORS = ("dmd-som", "qdeim", "uniform")
DEFAULT_SELECTOR = "dmd-som"
#: Default number of retained samples n_p [A].
DEFAULT_N_POINTS = 40
FILLS = ("maxvar", "none")


def _zscore(a: np.ndarray) -> np.ndarray:
    sd = a.std(axis=0)
    return (a - a.mean(axis=0)) / np.where(sd > 0, sd, 1.0)


def _enc(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"dtype": "<f8", "shape": list(a.shape), "b64": base64.b64encode(a.tobytes()).decode()}


def _dec(d: dict[str, Any]) -> np.ndarray:
    if d.get("dtype") != "<f8":
        raise ValueError(f"unsupported array dtype {d.get('dtype')!r}")
    a = np.frombuffer(base64.b64decode(d["b64"], validate=True), dtype="<f8")
    return a.reshape(d["shape"]).astype(float)


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _map_id(definition: dict[str, Any]) -> str:
    return hashlib.sha256(_canonical(definition)).hexdigest()[:16]


def fault_sensitivity(Y: np.ndarray, energy: float = DEFAULT_ENERGY) -> tuple[np.ndarray, int]:
    """Per-sample fault sensitivity ``σ²_i = Σ_{l≤r} s_l² U_il² / n_s`` and the rank ``r``.

    ``Y − ȳ = U S Vᵀ`` (centred snapshots); with ``r`` = all modes this is the variance of the
    signal across the fault conditions at sample ``i``; the energy-truncated version discards
    the incoherent tail (switching ripple).
    """
    Y = np.asarray(Y, dtype=float)
    U, s, _ = thin_svd(Y - Y.mean(axis=1, keepdims=True))
    r = energy_rank(s, energy, max_rank=max(1, Y.shape[1] - 1))
    return ((U[:, :r] * s[:r]) ** 2).sum(axis=1) / Y.shape[1], r


class EncodingMap:
    """Two-stage (DMD–SOM) informative compression of one manoeuvre's signal; see module doc.

    Parameters: ``selector`` (``dmd-som`` | ``qdeim`` | ``uniform``), ``n_points`` (n_p, the
    number of SOM neurons / retained samples), ``energy`` (cumulative-energy threshold for
    ``n_w``), ``rank`` (fixed ``n_w`` instead), ``center`` (``mean`` | ``none``), ``basis``
    (``dmd`` | ``pod``), ``dmd`` (``projected`` | ``exact`` modes), ``alpha`` (weight of the time
    column in ``T``), ``rule`` (``maxvar`` | ``prototype``), ``som_shape`` (default
    :func:`~mfdi_core.compression.som.grid_shape` of ``n_points``), ``epochs`` (batch SOM),
    ``fill`` (``maxvar`` | ``none``).
    """

    def __init__(self, selector: str = DEFAULT_SELECTOR, n_points: int = DEFAULT_N_POINTS, *,
                 energy: float = DEFAULT_ENERGY, rank: int | None = None, center: str = "mean",
                 basis: str = "dmd", dmd: str = "projected", alpha: float = 1.0,
                 rule: str = "maxvar", som_shape: tuple[int, int] | None = None,
                 epochs: int = 30, fill: str = "maxvar") -> None:
        if selector not in SELECTORS:
            raise ValueError(f"selector must be one of {SELECTORS}, got {selector!r}")
        if int(n_points) < 1:
            raise ValueError(f"n_points must be >= 1, got {n_points}")
        if fill not in FILLS:
            raise ValueError(f"fill must be one of {FILLS}, got {fill!r}")
        if som_shape is not None and int(som_shape[0]) * int(som_shape[1]) != int(n_points):
            raise ValueError(f"som_shape {tuple(som_shape)} does not have n_points = {n_points} "
                             "neurons")
        if not np.isfinite(alpha) or alpha < 0:
            raise ValueError(f"alpha must be a finite number >= 0, got {alpha}")
        self.config: dict[str, Any] = {
            "selector": selector, "n_points": int(n_points), "energy": float(energy),
            "rank": None if rank is None else int(rank), "center": center, "basis": basis,
            "dmd": dmd, "alpha": float(alpha), "rule": rule,
            "som_shape": None if som_shape is None else [int(v) for v in som_shape],
            "epochs": int(epochs), "fill": fill,
        }
        self._definition: dict[str, Any] | None = None
        self.diagnostics: dict[str, Any] = {}
        self._arrays: dict[str, np.ndarray] = {}
        self._idx: np.ndarray | None = None
        self._map_id: str | None = None

    # -- fitted attributes ---------------------------------------------------------------------
    def _fitted(self) -> dict[str, Any]:
        if self._definition is None:
            raise ValueError("EncodingMap is not fitted: call fit(database) or EncodingMap.load")
        return self._definition

    @property
    def sample_indices(self) -> np.ndarray:
        """x̂ as indices into the manoeuvre's sample grid (int64, sorted, unique; a copy)."""
        self._fitted()
        return self._idx.copy()

    @property
    def map_id(self) -> str:
        """Content hash (16 hex digits of SHA-256) of the map's definition."""
        self._fitted()
        return self._map_id

    @property
    def manoeuvre(self) -> str:
        """Key of the manoeuvre the map was built for (e.g. ``default@1``)."""
        return self._fitted()["manoeuvre"]

    @property
    def sample_rate_hz(self) -> float:
        """Sample rate of the signals the map accepts."""
        return float(self._fitted()["sample_rate_hz"])

    @property
    def n_samples(self) -> int:
        """Length ``n_e`` of the signals the map accepts."""
        return int(self._fitted()["n_samples"])

    @property
    def n_w(self) -> int:
        """Number of modes retained by the first stage (energy threshold)."""
        return int(self._fitted()["n_w"])

    @property
    def selector(self) -> str:
        """The point selector the map was fitted with."""
        return self.config["selector"]

    @property
    def n_points(self) -> int:
        """Number of retained samples ``len(sample_indices)``."""
        self._fitted()
        return int(len(self._idx))

    @property
    def x_hat(self) -> np.ndarray:
        """Times (s since the start of the manoeuvre) of the retained samples."""
        self._fitted()
        return self._arrays["x_hat"].copy()

    @property
    def params_hash(self) -> str:
        """Hash of the EMA parameters of the database the map was fitted on."""
        return str(self._fitted()["database"]["parameter_hash"])

    @property
    def definition(self) -> dict[str, Any]:
        """The hashed part of the map (a deep copy)."""
        return json.loads(json.dumps(self._fitted()))

    def __repr__(self) -> str:
        if self._definition is None:
            return f"EncodingMap(selector={self.selector!r}, unfitted)"
        return (f"EncodingMap(map_id={self.map_id!r}, selector={self.selector!r}, "
                f"manoeuvre={self.manoeuvre!r}, n_points={self.n_points}, n_w={self.n_w})")

    # -- fitting --------------------------------------------------------------------------------
    def fit(self, database: FaultDatabase) -> EncodingMap:
        """Select the informative samples from a fault database; returns ``self``."""
        if not isinstance(database, FaultDatabase):
            raise TypeError(f"fit needs a FaultDatabase, got {type(database).__name__}")
        cfg = self.config
        Y, x = database.Y, database.x
        n_e, n_s = Y.shape
        n_p = cfg["n_points"]
        if n_s < 3:
            raise ValueError(f"fit needs at least 3 snapshots (fault conditions), the database "
                             f"has {n_s}")
        if n_p > n_e:
            raise ValueError(f"n_points = {n_p} exceeds the {n_e} samples of the signal")
        if cfg["rank"] is not None and cfg["rank"] > n_s - 1:
            raise ValueError(f"rank {cfg['rank']} needs at least {cfg['rank'] + 1} snapshots, "
                             f"the database has {n_s} (fewer samples than modes)")
        sens, r = fault_sensitivity(Y, cfg["energy"])
        mean = Y.mean(axis=1)
        U, s, _ = thin_svd(Y - mean[:, None])
        diag: dict[str, Any] = {"sensitivity_rank": int(r), "n_empty_neurons": 0, "n_filled": 0}
        if cfg["selector"] == "uniform":
            idx = uniform_indices(n_e, n_p)
            n_w = modal_basis(Y, energy=cfg["energy"], basis="pod", center=cfg["center"],
                              rank=cfg["rank"]).n_w
        elif cfg["selector"] == "qdeim":
            if n_p > n_s - 1:
                raise ValueError(f"qdeim with {n_p} points needs {n_p} POD modes, i.e. at least "
                                 f"{n_p + 1} snapshots; the database has {n_s} (fewer samples "
                                 "than modes)")
            idx = qdeim_indices(U, n_p)
            n_w = n_p
        else:
            mb = modal_basis(Y, energy=cfg["energy"], basis=cfg["basis"], dmd_kind=cfg["dmd"],
                             center=cfg["center"], rank=cfg["rank"])
            n_w = mb.n_w
            T = np.column_stack([cfg["alpha"] * _zscore(x[:, None]), _zscore(mb.features)])
            shape = tuple(cfg["som_shape"]) if cfg["som_shape"] else grid_shape(n_p)
            som = batch_som(T, shape, epochs=cfg["epochs"])
            idx = select_per_neuron(T, som, sens, rule=cfg["rule"])
            n_empty = n_p - len(idx)
            diag.update(n_empty_neurons=int(n_empty), som_shape=list(shape),
                        som_quantization_error=som.quantization_error,
                        som_topographic_error=som.topographic_error,
                        energy_captured=float(mb.energy[n_w - 1]))
            if mb.eigenvalues is not None:
                diag["dmd_eigenvalues_abs"] = [float(v) for v in np.abs(mb.eigenvalues)]
            if n_empty and cfg["fill"] == "maxvar":
                idx = _fill_maxvar(idx, sens, n_p, gap=max(1, n_e // (4 * n_p)))
                diag["n_filled"] = int(len(idx) - (n_p - n_empty))
        idx = np.asarray(idx, dtype=np.int64)
        r_dec = int(min(r, len(idx)))
        self._idx = idx
        self._arrays = {"x_hat": x[idx].astype(float), "decoder_mean": mean,
                        "decoder_basis": U[:, :r_dec].copy()}
        diag["decoder_rank"] = r_dec
        diag["mean_sensitivity_selected"] = float(sens[idx].mean())
        diag["mean_sensitivity_all"] = float(sens.mean())
        self.diagnostics = diag
        self._definition = {
            "manoeuvre": database.manoeuvre, "sample_rate_hz": database.sample_rate_hz,
            "n_samples": int(n_e), "n_w": int(n_w), "config": dict(self.config),
            "sample_indices": [int(i) for i in idx],
            "database": {"n_s": int(n_s), "seed": database.seed,
                         "parameter_hash": database.parameter_hash,
                         "model_version": database.model_version,
                         "fidelity": database.fidelity, "extra": database.extra},
        }
        self._map_id = _map_id(self._definition)
        return self

    # -- online use -----------------------------------------------------------------------------
    def transform(self, signal: np.ndarray, *, manoeuvre: Any = None,
                  sample_rate_hz: float | None = None) -> np.ndarray:
        """Values ``ŷ = y(x̂)`` of a signal (``(n_e,)``, or ``(n, n_e)`` for a batch).

        ``manoeuvre`` (key, name or an object with ``.key``) and ``sample_rate_hz``, when given,
        must be those of the map; the signal must have the map's ``n_samples`` samples and be
        finite. Every violation raises ``ValueError`` saying what differs.
        """
        d = self._fitted()
        if manoeuvre is not None:
            self._check_manoeuvre(manoeuvre)
        if sample_rate_hz is not None and not np.isclose(float(sample_rate_hz),
                                                         d["sample_rate_hz"], rtol=1e-9, atol=0):
            raise ValueError(f"signal sampled at {float(sample_rate_hz):g} Hz, but encoding map "
                             f"{self._map_id} was built for {d['sample_rate_hz']:g} Hz "
                             f"({d['manoeuvre']})")
        a = np.asarray(signal, dtype=float)
        if a.ndim not in (1, 2) or a.shape[-1] != d["n_samples"]:
            raise ValueError(f"signal has shape {a.shape}, but encoding map {self._map_id} expects "
                             f"{d['n_samples']} samples of manoeuvre {d['manoeuvre']} at "
                             f"{d['sample_rate_hz']:g} Hz")
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a.reshape(-1, a.shape[-1])).all(axis=0))
            raise ValueError(f"signal contains NaN/inf at samples {bad[:10].tolist()}")
        return a[..., self._idx]

    def _check_manoeuvre(self, manoeuvre: Any) -> None:
        mine = self.manoeuvre
        key = manoeuvre_key(manoeuvre)
        if key != mine:
            raise ValueError(f"signal is from manoeuvre {key!r}, but encoding map {self._map_id} "
                             f"was built for {mine!r}")

    def reconstruct(self, values: np.ndarray) -> np.ndarray:
        """Gappy-POD estimate of the full signal(s) from ``transform`` output (diagnostics)."""
        self._fitted()
        return gappy_reconstruct(values, self._idx, self._arrays["decoder_mean"],
                                 self._arrays["decoder_basis"])

    # -- persistence -----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The whole map as a JSON-able dict (the file content)."""
        d = self._fitted()
        body = {"definition": d, "diagnostics": self.diagnostics,
                "arrays": {k: _enc(v) for k, v in sorted(self._arrays.items())}}
        return {"format": MAP_FORMAT, "format_version": MAP_FORMAT_VERSION,
                "map_id": self._map_id, **body,
                "checksum": hashlib.sha256(_canonical(body)).hexdigest(),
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
    def from_dict(cls, doc: dict[str, Any], source: str = "encoding map") -> EncodingMap:
        """Rebuild a map from :meth:`to_dict` output, verifying format, checksum and map_id."""
        if isinstance(doc, dict) and doc.get("format") == "mfdi-channel-map":
            raise ValueError(f"{source}: a multi-channel map (format 'mfdi-channel-map'), not an "
                             "I-only encoding map; read it with "
                             "mfdi_core.compression.ChannelMap.load (or load_map, either kind)")
        if not isinstance(doc, dict) or doc.get("format") != MAP_FORMAT:
            raise ValueError(f"{source}: not an mfdi encoding map (format tag "
                             f"{doc.get('format') if isinstance(doc, dict) else None!r})")
        if doc.get("format_version") != MAP_FORMAT_VERSION:
            raise ValueError(f"{source}: unsupported encoding-map format version "
                             f"{doc.get('format_version')!r} (this mfdi reads "
                             f"{MAP_FORMAT_VERSION})")
        try:
            body = {"definition": doc["definition"], "diagnostics": doc["diagnostics"],
                    "arrays": doc["arrays"]}
            if hashlib.sha256(_canonical(body)).hexdigest() != doc["checksum"]:
                raise ValueError("checksum mismatch: the file is corrupt or was edited")
            d = body["definition"]
            if _map_id(d) != doc["map_id"]:
                raise ValueError("map_id does not match the definition")
            cfg = d["config"]
            m = cls(selector=cfg["selector"], n_points=cfg["n_points"], energy=cfg["energy"],
                    rank=cfg["rank"], center=cfg["center"], basis=cfg["basis"], dmd=cfg["dmd"],
                    alpha=cfg["alpha"], rule=cfg["rule"], som_shape=cfg["som_shape"],
                    epochs=cfg["epochs"], fill=cfg["fill"])
            idx = np.asarray(d["sample_indices"], dtype=np.int64)
            arrays = {k: _dec(v) for k, v in body["arrays"].items()}
            n_e = int(d["n_samples"])
            if (idx.ndim != 1 or len(idx) == 0 or idx.min() < 0 or idx.max() >= n_e
                    or (np.diff(idx) <= 0).any()):
                raise ValueError("sample_indices must be sorted, unique and within the signal")
            if arrays["decoder_basis"].shape[0] != n_e or arrays["x_hat"].shape != idx.shape:
                raise ValueError("array shapes do not match the definition")
        except (KeyError, TypeError, AttributeError, ValueError, base64.binascii.Error) as exc:
            raise ValueError(f"{source}: corrupt encoding map ({type(exc).__name__}: {exc})") \
                from None
        m._definition, m.diagnostics, m._arrays = d, body["diagnostics"], arrays
        m._idx, m._map_id = idx, doc["map_id"]
        return m

    @classmethod
    def load(cls, path: str | os.PathLike) -> EncodingMap:
        """Read a map written by :meth:`save`; a corrupt or foreign file raises ``ValueError``."""
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such encoding map file")
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: corrupt encoding map (not valid JSON: {exc})") from None
        return cls.from_dict(doc, source=str(path))


def _fill_maxvar(idx: np.ndarray, sens: np.ndarray, n_points: int, gap: int) -> np.ndarray:
    """Add the most sensitive unused samples, each ``≥ gap`` samples from every kept one."""
    keep = list(int(i) for i in idx)
    taken = np.zeros(len(sens), dtype=bool)
    for i in keep:
        taken[max(0, i - gap + 1):i + gap] = True
    for i in np.argsort(-sens, kind="stable"):
        if len(keep) >= n_points:
            break
        if not taken[i]:
            keep.append(int(i))
            taken[max(0, i - gap + 1):i + gap] = True
    return np.sort(np.asarray(keep, dtype=np.int64))
