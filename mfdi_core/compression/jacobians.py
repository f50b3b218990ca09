"""Training data of the Fisher selector: Jacobians of the expected signal at scaled-LHS faults.

``JacobianSet`` holds ``J_f = ∂μ/∂k`` (``n_values × 7``, all samples of some channels
concatenated in channel order, :class:`~mfdi_core.compression.channels.FullSignal`) at fault
vectors ``K[f]`` drawn like the map builder's training set (``scaled_lhs(n, seed, gamma)``).
Each J is :func:`mfdi_core.ema.observed.observed_jacobian`: central differences with a step
large against the switching floor, each side the mean of ``realisations`` independent HF runs
(``docs/identifiability.md`` §3). Cost: ``14 · realisations`` HF runs per fault.

File format [A]: one ``.npz`` (no pickles) with ``K`` (F, 7), ``J`` (F, n, 7), ``done`` (F,)
and ``metadata`` (JSON: ``format = "mfdi-jacobian-set"``, manoeuvre, channels, step,
realisations, seed, gamma, model identity). :func:`build_jacobians` checkpoints after every
fault, so an interrupted build resumes; a file built with other settings is an error.
"""
from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mfdi_core.compression.channels import DEFAULT_CHANNELS, FullSignal, parse_channels
from mfdi_core.compression.database import model_identity
from mfdi_core.sampling import DEFAULT_GAMMA, scaled_lhs

JACOBIAN_SET_FORMAT = "mfdi-jacobian-set"
#: Defaults of the training Jacobians (``docs/identifiability.md`` §3: step 0.03; 2
#: realisations keep the cost modest).
DEFAULT_STEP = 0.03
DEFAULT_REALISATIONS = 2
#: Default number of training faults of the Fisher selector [A].
DEFAULT_FISHER_FAULTS = 16


@dataclass(frozen=True, eq=False)
class JacobianSet:
    """Jacobians ``J`` (F, n_values, 7) of the full signal of ``channels`` at faults ``K``."""

    K: np.ndarray
    J: np.ndarray
    manoeuvre: str
    channels: tuple[str, ...]
    n_samples: int
    step: float
    realisations: int
    seed: int | None = None
    gamma: float = DEFAULT_GAMMA
    parameter_hash: str = ""
    model_version: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=float)
        J = np.asarray(self.J, dtype=float)
        chans = parse_channels(self.channels)
        if K.ndim != 2 or K.shape[1] != 7:
            raise ValueError(f"JacobianSet: K must be (n_faults, 7), got {K.shape}")
        want = (K.shape[0], int(self.n_samples) * len(chans), 7)
        if J.shape != want:
            raise ValueError(f"JacobianSet: J has shape {J.shape}, expected {want} "
                             f"({len(chans)} channels × {self.n_samples} samples)")
        if not np.isfinite(J).all():
            raise ValueError("JacobianSet: J contains NaN/inf")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "J", J)
        object.__setattr__(self, "channels", chans)

    @property
    def n_faults(self) -> int:
        return int(self.K.shape[0])

    @property
    def observation(self) -> FullSignal:
        """The observation the Jacobians are of (every sample of ``channels``)."""
        return FullSignal(channels=self.channels, manoeuvre=self.manoeuvre,
                          n_samples=int(self.n_samples))

    def channel_rows(self, channel: str) -> np.ndarray:
        """Row indices of ``channel`` in ``J`` (axis 1)."""
        sl = self.observation.rows(channel)
        return np.arange(sl.start, sl.stop)

    def select(self, channels: str | Sequence[str] | None = None,
               faults: Sequence[int] | slice | None = None) -> JacobianSet:
        """The same Jacobians restricted to some channels and / or faults."""
        chans = self.channels if channels is None else parse_channels(channels)
        missing = [c for c in chans if c not in self.channels]
        if missing:
            raise ValueError(f"JacobianSet has channels {', '.join(self.channels)}, not "
                             f"{', '.join(missing)}")
        rows = np.concatenate([self.channel_rows(c) for c in chans])
        f = slice(None) if faults is None else faults
        return JacobianSet(K=self.K[f], J=self.J[f][:, rows], manoeuvre=self.manoeuvre,
                           channels=chans, n_samples=self.n_samples, step=self.step,
                           realisations=self.realisations, seed=self.seed, gamma=self.gamma,
                           parameter_hash=self.parameter_hash, model_version=self.model_version,
                           extra=dict(self.extra))

    def provenance(self) -> dict[str, Any]:
        """What a map fitted on this set records about its training data (JSON)."""
        return {"kind": "jacobians", "n_faults": self.n_faults, "seed": self.seed,
                "gamma": float(self.gamma), "step": float(self.step),
                "realisations": int(self.realisations), "channels": list(self.channels),
                "parameter_hash": self.parameter_hash, "model_version": self.model_version,
                "fidelity": "hf", "sampler": "scaled_lhs"}

    def metadata(self) -> dict[str, Any]:
        return {"format": JACOBIAN_SET_FORMAT, "manoeuvre": self.manoeuvre,
                "channels": list(self.channels), "n_samples": int(self.n_samples),
                "step": float(self.step), "realisations": int(self.realisations),
                "seed": self.seed, "gamma": float(self.gamma),
                "parameter_hash": self.parameter_hash, "model_version": self.model_version,
                "n_faults": self.n_faults, "extra": self.extra}

    def save(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        _savez(path, K=self.K, J=self.J, done=np.ones(self.n_faults, dtype=bool),
               metadata=np.array(json.dumps(self.metadata(), sort_keys=True)))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> JacobianSet:
        """Read a complete set written by :meth:`save` / :func:`build_jacobians`."""
        z, meta = _read(Path(path))
        if not z["done"].all():
            raise ValueError(f"{path}: incomplete Jacobian set ({int(z['done'].sum())} of "
                             f"{len(z['done'])} faults); finish it with build_jacobians")
        return cls(K=z["K"], J=z["J"], manoeuvre=meta["manoeuvre"],
                   channels=tuple(meta["channels"]), n_samples=meta["n_samples"],
                   step=meta["step"], realisations=meta["realisations"], seed=meta["seed"],
                   gamma=meta["gamma"], parameter_hash=meta["parameter_hash"],
                   model_version=meta["model_version"], extra=meta.get("extra", {}))


def _savez(path: Path, **arrays: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    os.replace(tmp, path)


def _read(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such Jacobian set")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {n: np.array(z[n]) for n in ("K", "J", "done")}
            meta = json.loads(str(z["metadata"]))
    except Exception as exc:  # noqa: BLE001 - any unreadable file is reported the same way
        raise ValueError(f"{path}: not a readable {JACOBIAN_SET_FORMAT} file ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != JACOBIAN_SET_FORMAT:
        raise ValueError(f"{path}: not a {JACOBIAN_SET_FORMAT} file")
    return arrays, meta


def build_jacobians(manoeuvre: str = "default", n_faults: int = DEFAULT_FISHER_FAULTS,
                    seed: int = 0, channels: str | Sequence[str] = DEFAULT_CHANNELS, *,
                    step: float = DEFAULT_STEP, realisations: int = DEFAULT_REALISATIONS,
                    gamma: float = DEFAULT_GAMMA, K: np.ndarray | None = None,
                    workers: int | None = None, path: str | os.PathLike | None = None,
                    progress: Callable[[int, int], None] | None = None,
                    params: Any = None) -> JacobianSet:
    """Jacobians of the full signal of ``channels`` at ``scaled_lhs(n_faults, seed, gamma)``.

    ``K`` replaces the design (``seed`` is then recorded as None). Results do not depend on
    ``workers``. With ``path`` the set is checkpointed after every fault and resumed.
    ``params`` (``EMAParameters``, default nominal): the unit simulated (its hash recorded).
    """
    from mfdi_core.ema.manoeuvre import get_manoeuvre
    from mfdi_core.ema.observed import observed_jacobian

    man = get_manoeuvre(manoeuvre)
    obs = FullSignal.of(man.key, channels)
    if K is None:
        if int(n_faults) < 1:
            raise ValueError(f"n_faults must be >= 1, got {n_faults}")
        KK = scaled_lhs(int(n_faults), seed=seed, gamma=gamma)
    else:
        from mfdi_core.ema.faults import validate_fault_batch

        KK, seed = validate_fault_batch(K), None
    if int(realisations) < 1:
        raise ValueError(f"realisations must be >= 1, got {realisations}")
    phash, version = model_identity(params)
    meta = {"format": JACOBIAN_SET_FORMAT, "manoeuvre": man.key, "channels": list(obs.channels),
            "n_samples": obs.n_samples, "step": float(step), "realisations": int(realisations),
            "seed": seed, "gamma": float(gamma), "parameter_hash": phash,
            "model_version": version, "n_faults": int(len(KK)), "extra": {}}
    J = np.zeros((len(KK), obs.n_points, 7))
    done = np.zeros(len(KK), dtype=bool)
    p = Path(path) if path is not None else None
    if p is not None and p.exists():
        z, old = _read(p)
        if old != meta or not np.array_equal(z["K"], KK):
            raise ValueError(f"{p}: Jacobian set was built with other settings (manoeuvre, "
                             "channels, design, step, realisations or model differ); remove it "
                             "or choose another path")
        J, done = z["J"], z["done"].astype(bool)
    for f in np.flatnonzero(~done):
        J[f] = observed_jacobian(KK[f], obs, step=step, realisations=int(realisations),
                                 params=params, workers=workers)
        done[f] = True
        if p is not None:
            _savez(p, K=KK, J=J, done=done, metadata=np.array(json.dumps(meta, sort_keys=True)))
        if progress is not None:
            progress(int(done.sum()), len(KK))
    return JacobianSet(K=KK, J=J, manoeuvre=man.key, channels=obs.channels,
                       n_samples=obs.n_samples, step=float(step), realisations=int(realisations),
                       seed=seed, gamma=float(gamma), parameter_hash=phash,
                       model_version=version)
