"""Turn a test-bench CSV acquisition into a bag of ``StatorCurrents`` chunks (no ROS).

CSV format (documented for users in ``docs/bags.md``; example: ``bags/example_bench.csv``):

* Optional comment lines starting with ``#``, then one header row with column names, then one
  row per acquired sample. Separator ``,``; decimal point ``.``; every cell must be a finite
  number.
* Columns, by *role* (``--columns role=name,...`` maps roles to other header names):

  ==================== ====== ===========================================================
  role                 unit   meaning
  ==================== ====== ===========================================================
  ``time``             s      acquisition time, strictly increasing, uniformly sampled
  ``phase_a/b/c``      A      stator phase currents
  ``torque_sign``      any    the motor torque Tm, or any signal with its sign (e.g. the
                              drive's torque command or a ±1 flag); only its sign is used
  ``equivalent_current`` A    I, if the bench computes it (then ``torque_sign`` is optional)
  ``position_command`` rad    surface position command
  ``position``         rad    measured surface position (LVDT)
  ``manoeuvre_id``     —      optional integer; splits the rows into manoeuvres (> 0)
  ==================== ====== ===========================================================

* When ``equivalent_current`` is absent, I is computed per row by the contract formula
  I = ½(|iA|+|iB|+|iC|)·sign(Tm) (the monitored-signal contract, ``docs/contracts.md`` §2). If
  the acquisition rate (from the time column) is an integer multiple m of ``--sample-rate``,
  every m consecutive rows are box-averaged into one output sample (I is computed before
  averaging, as the contract says).

Errors are :class:`CsvError` (a ``ValueError``) with one line ``FILE[:LINE]: problem``.
"""
from __future__ import annotations

import csv
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mfdi_core.bags.stream import Chunk, chunk_signal
from mfdi_core.ema.signal import box_average, monitored_current

ROLES: tuple[str, ...] = ("time", "phase_a", "phase_b", "phase_c", "torque_sign",
                          "equivalent_current", "position_command", "position", "manoeuvre_id")
REQUIRED: tuple[str, ...] = ("time", "phase_a", "phase_b", "phase_c", "position_command",
                             "position")
OPTIONAL: tuple[str, ...] = ("torque_sign", "equivalent_current", "manoeuvre_id")
#: How far the acquisition/output rate ratio may be from an integer.
RATIO_TOLERANCE = 0.01


class CsvError(ValueError):
    """A CSV file that cannot be converted; the message names the file (and line)."""


@dataclass
class CsvManoeuvre:
    """One manoeuvre read from a CSV, at the output sample rate."""

    manoeuvre_id: int
    time_s: np.ndarray                 # time of each output sample (first row of its box)
    phase_currents: np.ndarray         # (n, 3)
    equivalent_current: np.ndarray
    position_command: np.ndarray
    position: np.ndarray
    averaged_rows: int                 # m, rows per output sample
    dropped_rows: int                  # trailing rows that did not fill a whole box


def parse_columns(spec: str | Sequence[str] | None) -> dict[str, str]:
    """Parse ``role=name[,role=name...]`` (also several arguments) into a role→column map."""
    mapping = {role: role for role in ROLES}
    if not spec:
        return mapping
    items: list[str] = []
    for part in [spec] if isinstance(spec, str) else list(spec):
        items.extend(p for p in part.split(",") if p.strip())
    for item in items:
        role, sep, name = item.partition("=")
        role, name = role.strip(), name.strip()
        if not sep or not name:
            raise CsvError(f"--columns: expected role=column, got {item!r}")
        if role not in ROLES:
            raise CsvError(f"--columns: unknown role {role!r} (roles: {', '.join(ROLES)})")
        mapping[role] = name
    return mapping


def _read_table(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """Header and ``(line_number, cells)`` rows, skipping ``#`` comments and blank lines."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise CsvError(f"{path}: file not found") from None
    except UnicodeDecodeError:
        raise CsvError(f"{path}: not a text (UTF-8) CSV file") from None
    except OSError as exc:
        raise CsvError(f"{path}: cannot read ({exc.strerror})") from None
    header: list[str] | None = None
    rows: list[tuple[int, list[str]]] = []
    for lineno, cells in enumerate(csv.reader(text.splitlines()), start=1):
        if not cells or all(not c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in cells]
        if header is None:
            header = cells
            continue
        rows.append((lineno, cells))
    if header is None:
        raise CsvError(f"{path}: empty CSV file (no header row)")
    if not rows:
        raise CsvError(f"{path}: no data rows after the header")
    return header, rows


def _column(path: Path, rows: list[tuple[int, list[str]]], index: int, name: str
            ) -> np.ndarray:
    out = np.empty(len(rows), dtype=np.float64)
    for i, (lineno, cells) in enumerate(rows):
        if index >= len(cells):
            raise CsvError(f"{path}:{lineno}: row has {len(cells)} cells, column {name!r} "
                           "is missing")
        cell = cells[index]
        try:
            value = float(cell)
        except ValueError:
            raise CsvError(f"{path}:{lineno}: non-numeric value {cell!r} in column "
                           f"{name!r}") from None
        if not math.isfinite(value):
            raise CsvError(f"{path}:{lineno}: non-finite value {cell!r} in column {name!r}")
        out[i] = value
    return out


def read_csv(path: str | os.PathLike[str], sample_rate_hz: float,
             columns: Mapping[str, str] | None = None) -> list[CsvManoeuvre]:
    """Read and check a bench CSV; return its manoeuvres at ``sample_rate_hz``."""
    path = Path(path)
    rate = float(sample_rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise CsvError(f"{path}: --sample-rate must be a positive number, got {sample_rate_hz}")
    cols = dict(parse_columns(None) if columns is None else columns)
    header, rows = _read_table(path)
    index = {name: i for i, name in enumerate(header)}
    missing = [f"{cols[r]!r}" + ("" if cols[r] == r else f" ({r})")
               for r in REQUIRED if cols[r] not in index]
    if cols["torque_sign"] not in index and cols["equivalent_current"] not in index:
        missing.append(f"{cols['torque_sign']!r} or {cols['equivalent_current']!r} "
                       "(torque sign or equivalent current)")
    if missing:
        raise CsvError(f"{path}: missing column(s) {', '.join(missing)}; header has: "
                       f"{', '.join(header)}")
    data = {role: _column(path, rows, index[cols[role]], cols[role])
            for role in ROLES if cols[role] in index}
    lines = np.array([lineno for lineno, _ in rows])
    t = data["time"]
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise CsvError(f"{path}:{lines[i]}: time {t[i]:g} s does not increase (previous row "
                       f"{t[i - 1]:g} s); the time column must be strictly increasing")
    if "equivalent_current" in data:
        current = data["equivalent_current"]
    else:
        current = monitored_current(
            np.column_stack([data["phase_a"], data["phase_b"], data["phase_c"]]),
            data["torque_sign"])
    mids = data.get("manoeuvre_id")
    if mids is None:
        groups = [(1, np.arange(len(t)))]
    else:
        if np.any(mids != np.round(mids)) or np.any(mids <= 0):
            i = int(np.flatnonzero((mids != np.round(mids)) | (mids <= 0))[0])
            raise CsvError(f"{path}:{lines[i]}: manoeuvre_id must be a positive integer, got "
                           f"{mids[i]:g}")
        change = np.flatnonzero(np.diff(mids) != 0) + 1
        bounds = [0, *change.tolist(), len(t)]
        groups = [(int(mids[a]), np.arange(a, b))
                  for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
        seen: set[int] = set()
        for mid, idx in groups:
            if mid in seen:
                raise CsvError(f"{path}:{lines[idx[0]]}: manoeuvre_id {mid} appears again "
                               "after other manoeuvres; rows of one manoeuvre must be contiguous")
            seen.add(mid)
    out = []
    for mid, idx in groups:
        out.append(_resample(path, lines[idx], rate, mid, t[idx], current[idx],
                             np.column_stack([data["phase_a"][idx], data["phase_b"][idx],
                                              data["phase_c"][idx]]),
                             data["position_command"][idx], data["position"][idx]))
    return out


def _resample(path: Path, lines: np.ndarray, rate: float, mid: int, t: np.ndarray,
              current: np.ndarray, phases: np.ndarray, pos_cmd: np.ndarray, pos: np.ndarray
              ) -> CsvManoeuvre:
    if len(t) < 2:
        raise CsvError(f"{path}:{lines[0]}: manoeuvre {mid} has a single row; cannot "
                       "determine its sample rate")
    dt = np.diff(t)
    acq_rate = 1.0 / float(np.median(dt))
    ratio = acq_rate / rate
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > RATIO_TOLERANCE * max(m, 1):
        raise CsvError(f"{path}: manoeuvre {mid} is sampled at {acq_rate:.6g} Hz, not an "
                       f"integer multiple of --sample-rate {rate:g} Hz")
    irregular = np.flatnonzero(np.abs(dt * acq_rate - 1.0) > 0.5)
    if irregular.size:
        i = int(irregular[0]) + 1
        raise CsvError(f"{path}:{lines[i]}: irregular sampling: step {dt[i - 1]:g} s where "
                       f"{1.0 / acq_rate:g} s is expected (missing or repeated rows?)")
    n_out = len(t) // m
    if n_out < 1:
        raise CsvError(f"{path}: manoeuvre {mid} has {len(t)} rows, fewer than one output "
                       f"sample ({m} rows)")
    used = n_out * m

    def box(x: np.ndarray) -> np.ndarray:
        return box_average(x[:used], m)

    return CsvManoeuvre(manoeuvre_id=mid, time_s=t[:used:m].copy(),
                        phase_currents=box(phases), equivalent_current=box(current),
                        position_command=box(pos_cmd), position=box(pos), averaged_rows=m,
                        dropped_rows=len(t) - used)


def csv_to_chunks(path: str | os.PathLike[str], sample_rate_hz: float, *,
                  columns: Mapping[str, str] | None = None, manoeuvre: str = "default@1",
                  chunk_size: int = 50, time_offset_ns: int = 0) -> list[Chunk]:
    """Chunks of every manoeuvre of the CSV; header stamps = time column + ``time_offset_ns``."""
    chunks: list[Chunk] = []
    for man in read_csv(path, sample_rate_hz, columns):
        start_ns = int(time_offset_ns) + int(round(float(man.time_s[0]) * 1e9))
        chunks.extend(chunk_signal({"current": man.equivalent_current,
                                    "phase_currents": man.phase_currents,
                                    "position_command": man.position_command,
                                    "position": man.position},
                                   chunk_size, manoeuvre_id=man.manoeuvre_id,
                                   sample_rate_hz=float(sample_rate_hz), manoeuvre=manoeuvre,
                                   start_ns=start_ns))
    return chunks
