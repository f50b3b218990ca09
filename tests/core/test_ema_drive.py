"""The drive as built in the HF model: digital current control, device drops, DC link, ADC.

Each effect is a unit parameter whose default is the ideal drive; the physics checks below
compare a run with the effect against the ideal run of the same manoeuvre.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mfdi_core.ema import EMAParameters, default_parameters, parameter_hash, simulate
from mfdi_core.ema.adc import adc_lsb, quantise
from mfdi_core.ema.params import DRIVE_FIELDS

REPO = Path(__file__).resolve().parents[2]
#: Energy balance tolerance (as the ideal drive's test in test_ema.py).
POWER_BALANCE_TOL = 0.02


def _with(**kw: float) -> EMAParameters:
    return dataclasses.replace(default_parameters(), **kw)


def _overshoot(res: object, p: EMAParameters) -> float:
    """How far the largest phase current goes past the band around the current limit [A]."""
    return res.diagnostics["peak_phase_current_a"] - (p.i_max + 0.5 * p.hyst_band)


def test_ripple_grows_with_the_comparator_period() -> None:
    """With comparators evaluated every T_c a current runs past the band edge for up to T_c.

    During the current-limited slew the conducting pair is driven at di/dt ≈ (Vdc − 2 R i)/(2 L)
    (two phases in series, back-EMF small at the start): the overshoot past Imax + h/2 is then
    about that slope times T_c (the edge falls anywhere in the sampling interval; the largest
    of many is near the whole interval), and never more than T_c/dt steps of the largest step
    change.
    """
    p0 = default_parameters()
    slope = (p0.vdc - 2.0 * p0.r0 * p0.i_max) / (2.0 * p0.l0)
    ideal = simulate(np.zeros(7), manoeuvre="step", diagnostics=True)
    over = {0.0: _overshoot(ideal, p0)}
    for tc in (5e-6, 1e-5, 2e-5):
        p = _with(comparator_period=tc)
        res = simulate(np.zeros(7), manoeuvre="step", params=p, diagnostics=True)
        over[tc] = _overshoot(res, p)
        steps = round(tc / p.dt_hf)
        print(f"T_c = {tc * 1e6:4.0f} µs: overshoot {over[tc]:.3f} A, slope·T_c {slope * tc:.3f} A")
        assert 0.7 * slope * tc <= over[tc] <= steps * res.diagnostics["max_step_current_change_a"]
        # the position loop still holds the step (5°) with the slower current control
        assert abs(np.degrees(res.position[-1]) - 5.0) < 0.1
    assert over[0.0] <= ideal.diagnostics["max_step_current_change_a"]
    assert over[0.0] < over[5e-6] < over[1e-5] < over[2e-5]
    assert 1.6 < over[2e-5] / over[1e-5] < 2.4         # about proportional to T_c


def test_comparator_period_must_be_a_multiple_of_the_step() -> None:
    with pytest.raises(ValueError, match=r"comparator_period = 1.5e-06 s must be a whole "
                                         r"multiple of the HF step"):
        simulate(np.zeros(7), params=_with(comparator_period=1.5e-6))
    with pytest.raises(ValueError, match="comparator_period = -1e-05 is outside"):
        _with(comparator_period=-1e-5)


def test_device_drops_cost_the_expected_energy_and_the_balance_closes() -> None:
    """A conducting device drops V_f against its current: the devices dissipate
    V_f ∫ Σ|i_j| dt = 2 V_f ∫ |I| dt (I = ½ Σ|i_j| sign Tm), which the DC link supplies on
    top of the same copper losses and mechanical work; E_in = E_cu + E_mech + ΔE_mag + E_dev.
    """
    v_f = 2.0
    ideal = simulate(np.zeros(7), realisation=1, diagnostics=True)
    drop = simulate(np.zeros(7), params=_with(device_drop=v_f), realisation=1,
                    diagnostics=True)
    d, d0 = drop.diagnostics, ideal.diagnostics
    expected = 2.0 * v_f * float(np.sum(np.abs(drop.current))) * (drop.t[1] - drop.t[0])
    print(f"device energy {d['energy_device_j']:.3f} J, 2 V_f ∫|I| dt {expected:.3f} J; "
          f"DC-link energy {d0['energy_in_j']:.3f} → {d['energy_in_j']:.3f} J")
    assert abs(d["energy_device_j"] / expected - 1.0) < 0.05
    assert d0["energy_device_j"] == 0.0
    extra = d["energy_in_j"] - d0["energy_in_j"]
    assert abs(extra / d["energy_device_j"] - 1.0) < 0.05
    assert abs(d["energy_mech_j"] / d0["energy_mech_j"] - 1.0) < 0.01
    residual = (d["energy_in_j"] - d["energy_copper_j"] - d["energy_mech_j"]
                - d["energy_magnetic_end_j"] - d["energy_device_j"])
    assert abs(residual) / d["energy_in_j"] < POWER_BALANCE_TOL
    # without the device term the balance would miss by the drops' share (≈ 14 % here)
    assert (residual + d["energy_device_j"]) / d["energy_in_j"] > 5 * POWER_BALANCE_TOL


def test_dc_link_voltage_bounds_the_motor_speed() -> None:
    """The back-EMF of the conducting pair, 2 k_e0 ωm, cannot exceed Vdc: a low DC link caps
    the slew speed, below the speed the nominal 270 V link reaches."""
    nominal = simulate(np.zeros(7), diagnostics=True).diagnostics["peak_motor_speed_rad_s"]
    for vdc in (150.0, 100.0):
        p = _with(vdc=vdc)
        peak = simulate(np.zeros(7), params=p, diagnostics=True).diagnostics[
            "peak_motor_speed_rad_s"]
        cap = p.vdc / (2.0 * p.ke0)
        print(f"Vdc {vdc:.0f} V: peak motor speed {peak:.1f} rad/s (cap {cap:.1f}; "
              f"{nominal:.1f} at 270 V)")
        assert peak <= cap
        assert peak < nominal
    assert peak > 0.85 * cap      # at 100 V the slew runs at the supply's limit


def test_adc_quantisation_error_within_half_an_lsb() -> None:
    """12 bit over ±25 A: readings on the 12.2 mA grid, each within q/2 of the noisy signal;
    with 20 mA of noise dithering the converter the error has mean ≈ 0 and RMS ≈ q/√12."""
    p = _with(adc_bits=12, adc_full_scale=25.0)
    q = adc_lsb(p)
    assert q == pytest.approx(50.0 / 4096)
    k = np.array([0.1, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
    raw = simulate(k, noise_std=0.02, seed=4)
    adc = simulate(k, noise_std=0.02, seed=4, params=p)
    for a, b in ((adc.current, raw.current), (adc.phase_currents, raw.phase_currents)):
        err = a - b
        assert np.max(np.abs(err)) <= 0.5 * q * (1 + 1e-12)
        assert np.max(np.abs(a / q - np.round(a / q))) < 1e-9
        assert abs(np.mean(err)) < 0.05 * q
        assert abs(np.sqrt(np.mean(err * err)) / (q / np.sqrt(12.0)) - 1.0) < 0.1
    # a noise-free run is the expected signal: no quantisation
    assert np.array_equal(simulate(k, params=p).current, simulate(k).current)
    # out of range: clipped to the converter's codes
    assert np.array_equal(quantise(np.array([-30.0, 30.0]), p), [-25.0, 25.0 - q])


def test_ideal_drive_is_the_nominal_model() -> None:
    """The defaults are the ideal drive: same outputs bit for bit, same hash, and a parameter
    file written before the drive fields existed still loads."""
    p = default_parameters()
    assert (p.comparator_period, p.device_drop, p.adc_bits) == (0.0, 0.0, 0)
    explicit = _with(comparator_period=0.0, device_drop=0.0, adc_bits=0)
    assert parameter_hash(explicit) == parameter_hash(p)
    shipped = REPO / "config" / "units" / "bench_unit.yaml"
    shipped_map = json.loads((REPO / "config" / "units" / "bench_unit.map.json").read_text())
    unit = EMAParameters.from_yaml(shipped)
    assert not any(name in shipped.read_text() for name in DRIVE_FIELDS)
    assert parameter_hash(unit) == shipped_map["definition"]["database"]["parameter_hash"]
    for name, value in (("comparator_period", 1e-5), ("device_drop", 2.0), ("adc_bits", 12),
                        ("adc_full_scale", 20.0)):
        assert parameter_hash(_with(**{name: value})) != parameter_hash(p), name


@pytest.mark.parametrize("text, match", [
    ("adc_bits: 12.5", r"adc_bits: 12.5 is not an integer"),
    ("adc_bits: 30", r"adc_bits: 30 is outside the allowed range \[0, 24\]"),
    ("device_drop: -2", r"device_drop: -2 is outside the allowed range \[0.0, \+inf\)"),
    ("device_drop: abc", r"device_drop: 'abc' is not a number"),
])
def test_bad_drive_values(tmp_path: Path, text: str, match: str) -> None:
    key = text.split(":")[0]
    lines = [ln for ln in default_parameters().to_yaml().splitlines()
             if not ln.startswith(key + ":")]
    path = tmp_path / "unit.yaml"
    path.write_text("\n".join([*lines, text]) + "\n")
    with pytest.raises(ValueError, match=match):
        EMAParameters.from_yaml(path)
