"""Nominal EMA parameters (``docs/models.md`` §2, a contract) as an immutable configuration.

Every field carries its unit, provenance tag and meaning in its ``metadata`` (also listed in
the table below and written as comments by :meth:`EMAParameters.to_yaml`). Tags: [C]
confirmed from a public source, [R] recalled from the PoliTO / Stevens–Lewis literature, [A]
assumed by this project. The set is this project's self-consistent 270 VDC BLDC EMA for an
elevator-like surface [A]; only the F-16 short-period coefficients are [C] (Stevens & Lewis).

A user describes their own actuator with a flat YAML file of the keys that differ from the
nominal set, each at most once (:meth:`EMAParameters.from_yaml`; a key left out keeps its
nominal value, so ``vdc: 250`` alone is a unit; ``default_parameters().to_yaml(path)`` writes
them all). Every bad key is named with its reason (unknown key, not a number, out of range).
The keys of the drive as built (:data:`DRIVE_FIELDS`: comparator update period, device forward
drop, current ADC) default to the ideal drive of the nominal model, and while they stay at
those defaults they do not enter :func:`parameter_hash` either, so a parameter set written
before they existed loads, simulates and hashes as it did.
"""
from __future__ import annotations

import difflib
import hashlib
import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml


def _p(default: float, unit: str, tag: str, doc: str, lo: float | None = None,
       lo_open: bool = True, hi: float | None = None, hi_open: bool = True) -> Any:
    return field(default=default, metadata={"unit": unit, "tag": tag, "doc": doc, "lo": lo,
                                            "lo_open": lo_open, "hi": hi, "hi_open": hi_open})


#: The drive as built (HF): optional in a parameter file, left out of the hash at their ideal
#: defaults.
DRIVE_FIELDS: tuple[str, ...] = ("comparator_period", "device_drop", "adc_bits",
                                 "adc_full_scale")
#: Fields that hold integers.
INTEGER_FIELDS: tuple[str, ...] = ("pole_pairs", "adc_bits")
POS = {"lo": 0.0}                      # strictly positive
NONNEG = {"lo": 0.0, "lo_open": False}  # >= 0


@dataclass(frozen=True)
class EMAParameters:
    """Physical, control and numerical parameters of the EMA (HF and LF).

    Each field's ``metadata`` holds ``unit``, ``tag`` ([C]/[R]/[A]) and ``doc``; the values are
    docs/models.md §2 unless stated. Construction checks every value's allowed range and raises
    ``ValueError`` naming the field.
    """

    # --- supply and motor (BLDC, 120° trapezoidal) ---------------------------------------
    vdc: float = _p(270.0, "V", "[A]", "DC-link voltage (calibratable): each HF leg switches "
                    "±Vdc/2, the LF applies ±Vdc; also sets the HF and LF step limits", **POS)
    pole_pairs: int = _p(4, "-", "[A]", "pole pairs p; θe = p θm", lo=1, lo_open=False)
    r0: float = _p(1.2, "Ω", "[A]", "nominal phase resistance R0", **POS)
    l0: float = _p(2.5e-3, "H", "[A]", "nominal effective phase inductance L0 = L − M", **POS)
    ke0: float = _p(0.20, "V·s/rad", "[A]",
                    "nominal flat-top phase coupling k_e0 (= N·m/A); kt_eq = 2 k_e0", **POS)
    i_max: float = _p(12.0, "A", "[A]", "current reference limit Imax", **POS)
    hyst_band: float = _p(1.0, "A", "[A]", "total hysteresis band h of each phase comparator",
                          **POS)
    jm: float = _p(4.0e-4, "kg·m²", "[A]", "motor-side inertia Jm (rotor + pinion)", **POS)
    cm: float = _p(2.0e-4, "N·m·s/rad", "[A]", "motor-side viscous coefficient Cm", **NONNEG)
    fs0: float = _p(0.10, "N·m", "[A]", "nominal static (breakaway) friction FS0, motor side",
                    **NONNEG)
    fd0: float = _p(0.06, "N·m", "[A]", "nominal dynamic (Coulomb) friction FD0, motor side",
                    **NONNEG)
    # --- transmission ----------------------------------------------------------------------
    gear_ratio: float = _p(250.0, "-", "[A]", "overall ratio N = θm/θu", **POS)
    efficiency: float = _p(0.9, "-", "[A]", "transmission efficiency η", lo=0.0, hi=1.0,
                           hi_open=False)
    kt: float = _p(1.5e5, "N·m/rad", "[A]", "output-side transmission stiffness Kt", **POS)
    ct: float = _p(77.0, "N·m·s/rad", "[A]", "output-side transmission damping Ct", **NONNEG)
    backlash0: float = _p(2e-4, "rad", "[A]", "nominal total backlash BL0 (output side)",
                          **NONNEG)
    backlash_max: float = _p(5e-3, "rad", "[A]", "total backlash at k2 = 1, BLmax", **NONNEG)
    # --- surface ---------------------------------------------------------------------------
    ju: float = _p(1.0, "kg·m²", "[A]", "surface (user) inertia Ju about the hinge", **POS)
    cu: float = _p(10.0, "N·m·s/rad", "[A]", "surface viscous coefficient Cu", **NONNEG)
    theta_max: float = _p(math.radians(27.0), "rad", "[A]",
                          "end-stop angle θmax (±27°; command range ±25°)", **POS)
    # --- control ---------------------------------------------------------------------------
    kp: float = _p(6250.0, "(rad/s)/rad", "[A]", "position PID proportional gain → ω_ref",
                   **NONNEG)
    ki: float = _p(0.0, "(rad/s)/(rad·s)", "[A]", "position PID integral gain", **NONNEG)
    kd: float = _p(10.0, "(rad/s)/(rad/s)", "[A]", "position PID derivative gain", **NONNEG)
    tau_d: float = _p(2e-3, "s", "[A]", "position PID derivative filter time constant τD",
                      **POS)
    pos_deadband: float = _p(5e-5, "rad", "[A]", "position-error dead band db (HF only)",
                             **NONNEG)
    omega_max: float = _p(500.0, "rad/s", "[A]", "speed reference saturation ωmax", **POS)
    kpw: float = _p(0.312, "A/(rad/s)", "[A]", "speed PI proportional gain", **NONNEG)
    kiw: float = _p(23.4, "A/rad", "[A]", "speed PI integral gain", **NONNEG)
    # --- sensors (HF) ----------------------------------------------------------------------
    tau_lvdt: float = _p(3e-4, "s", "[A]",
                         "LVDT position low-pass time constant (0.2–0.5 ms, docs/models.md §3.6)",
                         **POS)
    lvdt_quant: float = _p(0.0, "rad", "[A]", "LVDT quantisation step (0 = off; §3.6 option 1e-5)",
                           **NONNEG)
    hall_gain_w: float = _p(0.5, "-", "[A]",
                            "Hall speed observer: speed correction gain per edge", **NONNEG)
    hall_gain_d: float = _p(0.0, "-", "[A]",
                            "Hall speed observer: load-torque correction gain per edge", **NONNEG)
    hall_speed: float = _p(0.0, "-", "[A]", "speed feedback: 1 = Hall-edge observer, 0 = ideal ω",
                           lo=0.0, lo_open=False, hi=1.0, hi_open=False)
    tau_hall: float = _p(3e-4, "s", "[A]", "low-pass time constant on the Hall speed estimate "
                         "(0 = none)", **NONNEG)
    hall_hyst: float = _p(math.radians(2.0), "rad (electrical)", "[A]",
                          "angular hysteresis of the Hall switching edges", **NONNEG)
    # --- load: hinge moment and linearised F-16 short period ---------------------------------
    hinge_hq: float = _p(1500.0, "N·m", "[A]", "hinge-moment scale Hq = q̄ S_e c_e (scaled)",
                         **NONNEG)
    c_h_alpha: float = _p(-0.25, "1/rad", "[A]", "hinge-moment derivative C_hα")
    c_h_delta: float = _p(-0.5, "1/rad", "[A]", "hinge-moment derivative C_hδ")
    f16_a11: float = _p(-1.01887, "1/s", "[C]", "F-16 short period dα/dt ← α (Stevens & Lewis)")
    f16_a12: float = _p(0.90506, "-", "[C]", "F-16 short period dα/dt ← q")
    f16_b1: float = _p(-0.00215, "1/(s·deg)", "[C]", "F-16 short period dα/dt ← δe [deg]")
    f16_a21: float = _p(0.82225, "1/s²", "[C]", "F-16 short period dq/dt ← α")
    f16_a22: float = _p(-1.07741, "1/s", "[C]", "F-16 short period dq/dt ← q")
    f16_b2: float = _p(-0.17555, "1/(s²·deg)", "[C]", "F-16 short period dq/dt ← δe [deg]")
    k_load_lf: float = _p(750.0, "N·m/rad", "[A]", "LF load stiffness K_L = Hq |C_hδ|",
                          **NONNEG)
    # --- fault mapping constants (§1) ------------------------------------------------------
    friction_gain: float = _p(9.0, "-", "[A]", "a_f: friction factor 1 + a_f k1", **NONNEG)
    n_short_max: float = _p(0.5, "-", "[A]", "Nmax: shorted-turn fraction at k = 1", lo=0.0,
                            lo_open=False, hi=1.0)
    ecc_max: float = _p(0.5, "-", "[A]", "ζmax: eccentricity at k6 = 1", lo=0.0, lo_open=False,
                        hi=1.0)
    # --- the drive as built (HF; defaults = the ideal drive of the nominal model) -----------
    comparator_period: float = _p(
        0.0, "s", "[A]", "digital current control: the hysteresis comparators are evaluated "
        "every T_c and the gate state is held in between (e.g. 1e-5 for 100 kHz; 0 = every "
        "step, continuous); a multiple of the HF step", **NONNEG)
    device_drop: float = _p(
        0.0, "V", "[A]", "forward drop V_f of a conducting inverter device (IGBT or diode): "
        "v_j0 = s_j Vdc/2 − V_f sign(i_j) (e.g. about 2 V; 0 = ideal switches)", **NONNEG)
    adc_bits: int = _p(0, "bit", "[A]", "resolution of the current ADC that digitises the "
                       "measured phase currents and I (e.g. 12; 0 = no quantisation)", lo=0,
                       lo_open=False, hi=24, hi_open=False)
    adc_full_scale: float = _p(25.0, "A", "[A]", "current ADC input range ±full scale; "
                               "LSB = 2 full scale / 2^bits", **POS)
    # --- numerics (§6) ---------------------------------------------------------------------
    dt_hf: float = _p(1e-6, "s", "[A]",
                      "HF step: ≤ h L_eq/(10 Vdc) ≈ 1.9 µs resolves each band excursion", **POS)
    dt_lf: float = _p(1e-5, "s", "[A]", "LF step (sign-function chattering ≈ Vdc dt / L_eq)",
                      **POS)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in INTEGER_FIELDS:
                if (isinstance(value, bool) or not isinstance(value, (int, float))
                        or not float(value).is_integer()):
                    lo = f.metadata["lo"]
                    raise ValueError(f"parameter {f.name} must be an integer >= {lo}, "
                                     f"got {value!r}")
                object.__setattr__(self, f.name, int(value))
                value = int(value)
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"parameter {f.name} must be a number, got {value!r}")
            else:
                object.__setattr__(self, f.name, float(value))
                value = float(value)
            _check_field(f.name, value, f.metadata)
        if self.backlash_max < self.backlash0:
            raise ValueError(f"parameter backlash_max = {self.backlash_max} must be >= "
                             f"backlash0 = {self.backlash0}")

    # ------------------------------------------------------------------------------------
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """All parameter names, in declaration order (the YAML keys)."""
        return tuple(f.name for f in fields(cls))

    def to_dict(self) -> dict[str, float | int]:
        """Plain mapping name → value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "parameters",
                  base: EMAParameters | None = None) -> EMAParameters:
        """Build from a mapping of the keys that differ from ``base`` (nominal by default).

        Every key left out keeps ``base``'s value, so a file states only what is known about
        a unit. Every bad key is reported, one clause each, in one ``ValueError``: an unknown
        key (with the closest known name), a value that is not a number (or not an integer),
        a value outside its allowed range (with the range and unit); then the checks between
        fields (``backlash_max`` >= ``backlash0``).
        """
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a mapping of parameter names to numbers, "
                             f"got {type(data).__name__}")
        meta = {f.name: f.metadata for f in fields(cls)}
        values: dict[str, Any] = {}
        errors: list[str] = []
        for key, raw in data.items():
            name = str(key)
            if name not in meta:
                errors.append(unknown_key_message(name, meta))
                continue
            value, error = _parse_value(name, raw, meta[name])
            if error:
                errors.append(error)
            else:
                values[name] = value
        if errors:
            raise ValueError(f"{source}: " + "; ".join(errors))
        try:
            return replace(default_parameters() if base is None else base, **values)
        except ValueError as exc:
            raise ValueError(f"{source}: {exc}") from None

    @classmethod
    def from_yaml(cls, path: str | Path, base: EMAParameters | None = None) -> EMAParameters:
        """Load a flat YAML mapping of the keys that differ from ``base`` (nominal by default);
        see :meth:`from_dict` for the errors. An empty file is ``base``."""
        return cls.from_dict(read_parameter_mapping(path), source=str(path), base=base)

    def to_yaml(self, path: str | Path | None = None) -> str:
        """Return (and optionally write) the YAML form, each key commented with unit and tag."""
        lines = ["# mfdi EMA parameters (docs/models.md §2); a key left out takes the "
                 "nominal value."]
        for f in fields(self):
            value = getattr(self, f.name)
            text = repr(value) if isinstance(value, float) else str(value)
            lines.append(f"{f.name}: {text}  # [{f.metadata['unit']}] {f.metadata['tag']} "
                         f"{f.metadata['doc']}")
        out = "\n".join(lines) + "\n"
        if path is not None:
            Path(path).write_text(out, encoding="utf-8")
        return out


class _UniqueKeyLoader(yaml.SafeLoader):
    """The safe loader, refusing a key written twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key {key!r} written twice", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_parameter_mapping(path: str | Path) -> dict[str, Any]:
    """The mapping of a parameter YAML file ({} for an empty one); ``ValueError`` naming the
    file for invalid YAML or a document that is not a mapping."""
    p = Path(path)
    with p.open("r", encoding="utf-8") as fh:
        try:
            data = yaml.load(fh, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
        except yaml.YAMLError as exc:
            raise ValueError(f"{p}: not valid YAML: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"{p}: expected a mapping of parameter names to numbers, got "
                         f"{type(data).__name__}")
    return data


def unknown_key_message(name: str, meta: dict[str, Any]) -> str:
    """The error clause of an unknown key, with the closest known names."""
    close = difflib.get_close_matches(name, list(meta), n=2, cutoff=0.6)
    hint = f" (did you mean {' or '.join(close)}?)" if close else \
        " (the keys are the EMAParameters fields, docs/models.md §2)"
    return f"{name}: unknown key{hint}"


def _parse_value(name: str, raw: Any, meta: Any) -> tuple[float | int | None, str]:
    """One file value as the field's number, or the error clause that says why not.

    PyYAML reads ``2.5e-3`` (no dot) as a string, so numeric strings are accepted.
    """
    value = raw
    if isinstance(raw, str):
        try:
            value = float(raw)
        except ValueError:
            return None, f"{name}: {raw!r} is not a number [{meta.get('unit')}]"
    if raw is None:
        return None, f"{name}: no value (a number [{meta.get('unit')}]; leave the key out " \
            "for the nominal value)"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None, f"{name}: {raw!r} is not a number [{meta.get('unit')}]"
    if name in INTEGER_FIELDS:
        if not float(value).is_integer():
            return None, f"{name}: {raw!r} is not an integer"
        value = int(value)
    try:
        _check_field(name, value, meta)
    except ValueError as exc:
        return None, f"{name}: {str(exc).removeprefix(f'parameter {name} = ')}"
    return value, ""


def _check_field(name: str, value: float, meta: Any) -> None:
    lo, hi = meta.get("lo"), meta.get("hi")
    ok = math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if meta.get("lo_open", True) else value >= lo
    if ok and hi is not None:
        ok = value < hi if meta.get("hi_open", True) else value <= hi
    if not ok:
        lb = "(" if meta.get("lo_open", True) else "["
        rb = ")" if meta.get("hi_open", True) else "]"
        rng = f"{lb}{'-inf' if lo is None else lo}, {'+inf' if hi is None else hi}{rb}"
        raise ValueError(f"parameter {name} = {value!r} is outside the allowed range {rng} "
                         f"[{meta.get('unit')}]")


def default_parameters() -> EMAParameters:
    """The project's nominal parameter set (docs/models.md §2)."""
    return EMAParameters()


def parameter_hash(params: EMAParameters) -> str:
    """Stable hex digest (SHA-256) of the parameter values, independent of process and order.

    A :data:`DRIVE_FIELDS` entry at its ideal default is left out, so the hash of a parameter
    set is what it was before those fields existed (maps and databases keep matching).
    """
    ideal = {f.name: f.default for f in fields(EMAParameters) if f.name in DRIVE_FIELDS}
    canon = {k: (float(v).hex() if isinstance(v, float) else int(v))
             for k, v in sorted(params.to_dict().items())
             if not (k in ideal and v == ideal[k])}
    return hashlib.sha256(json.dumps(canon, sort_keys=True).encode("utf-8")).hexdigest()
