"""A unit file that says what is known: partial parameter files, per-key errors, unit designs.

A parameter file states only what differs from the nominal set; every bad key is named with its
reason in one error; a design file's values are fixed and the rest of the candidate set is what
the calibration may fit (mfdi_core.ema.params, mfdi_core.fdi.unit, mfdi_core.fdi.parameter_model).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.fdi.parameter_model import CANDIDATES, deviation_bounds, usable_candidates
from mfdi_core.fdi.unit import load_design

REPO = Path(__file__).resolve().parents[2]
NOM = default_parameters()


def _file(tmp_path: Path, text: str, name: str = "unit.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_a_partial_file_changes_only_what_it_states(tmp_path: Path) -> None:
    p = EMAParameters.from_yaml(_file(tmp_path, "vdc: 250\ncomparator_period: 1.0e-5\n"))
    assert p == dataclasses.replace(NOM, vdc=250.0, comparator_period=1e-5)
    assert isinstance(p.vdc, float) and p.pole_pairs == 4
    assert EMAParameters.from_yaml(_file(tmp_path, "", "empty.yaml")) == NOM
    assert EMAParameters.from_yaml(_file(tmp_path, "# only a comment\n", "c.yaml")) == NOM
    # the full file written by to_yaml still loads to the same set and hash
    full = tmp_path / "full.yaml"
    p.to_yaml(full)
    assert EMAParameters.from_yaml(full) == p
    assert parameter_hash(EMAParameters.from_yaml(full)) == parameter_hash(p)
    # a partial file on another base keeps that base's values
    base = dataclasses.replace(NOM, r0=1.0)
    q = EMAParameters.from_dict({"vdc": 260}, base=base)
    assert (q.r0, q.vdc) == (1.0, 260.0)


@pytest.mark.parametrize("text, message", [
    ("vdc: abc\n", r"unit.yaml: vdc: 'abc' is not a number \[V\]$"),
    ("vdc: [270]\n", r"vdc: \[270\] is not a number"),
    ("vdc: true\n", r"vdc: True is not a number"),
    ("vdc:\n", r"vdc: no value \(a number \[V\]; leave the key out for the nominal value\)"),
    ("vdc: -270\n", r"vdc: -270 is outside the allowed range \(0.0, \+inf\) \[V\]"),
    ("vdc: .inf\n", r"vdc: inf is outside the allowed range"),
    ("efficiency: 1.2\n", r"efficiency: 1.2 is outside the allowed range \(0.0, 1.0\]"),
    ("pole_pairs: 4.5\n", r"pole_pairs: 4.5 is not an integer"),
    ("vcd: 270\n", r"vcd: unknown key \(did you mean vdc\?\)"),
    ("flux_capacitor: 1.21\n", r"flux_capacitor: unknown key \(the keys are the EMAParameters"),
    ("vdc: 270\nvdc: 280\n", r"not valid YAML: key 'vdc' written twice"),
    ("vdc: [\n", r"not valid YAML"),
    ("- vdc\n", r"expected a mapping of parameter names to numbers, got list"),
    ("backlash_max: 1.0e-5\n", r"backlash_max = 1e-05 must be >= backlash0 = 0.0002"),
])
def test_each_bad_key_is_named_with_its_reason(tmp_path: Path, text: str, message: str
                                              ) -> None:
    path = _file(tmp_path, text)
    with pytest.raises(ValueError, match=message) as err:
        EMAParameters.from_yaml(path)
    assert str(path) in str(err.value) and "missing" not in str(err.value)


def test_all_bad_keys_in_one_error(tmp_path: Path) -> None:
    path = _file(tmp_path, "vdc: abc\nr0: -1\nvcd: 3\nl0: 2.6e-3\n")
    with pytest.raises(ValueError) as err:
        EMAParameters.from_yaml(path)
    text = str(err.value)
    assert text.count(";") == 2 and "l0" not in text
    for clause in ("vdc: 'abc' is not a number", "r0: -1 is outside", "vcd: unknown key"):
        assert clause in text


def test_the_bench_design_states_the_data_sheet() -> None:
    d = load_design(REPO / "config" / "units" / "bench_unit_design.yaml")
    p = d.params
    assert (p.vdc, p.comparator_period, p.device_drop, p.adc_bits, p.adc_full_scale) == \
        (270.0, 1e-5, 2.0, 12, 25.0)
    assert p.tau_lvdt <= 0.1 * p.dt_hf          # no lag worth modelling
    assert set(d.fixed) == {"vdc", "comparator_period", "device_drop", "adc_bits",
                            "adc_full_scale", "tau_lvdt"}
    # every other parameter is nominal; the candidates are the default set less the fixed
    for name in EMAParameters.field_names():
        if name not in d.fixed:
            assert getattr(p, name) == getattr(NOM, name), name
    assert d.candidates == tuple(c for c in CANDIDATES if c not in d.fixed)
    assert d.to_dict()["parameter_hash"] == parameter_hash(p)


def test_the_candidates_cover_timing_and_the_drive() -> None:
    for name in ("tau_lvdt", "tau_d", "hyst_band", "vdc", "device_drop"):
        assert name in CANDIDATES
    # the ideal drive's device drop (0) has no relative deviation: left out, saying why
    keep, skipped = usable_candidates(NOM, CANDIDATES)
    assert "device_drop" not in keep and "relative deviation" in skipped["device_drop"]
    lo, hi = deviation_bounds(NOM, keep)        # every usable candidate has bounds
    assert (lo < 0).all() and (hi > 0).all()
    keep, skipped = usable_candidates(dataclasses.replace(NOM, device_drop=2.0), CANDIDATES,
                                      fixed=("vdc",))
    assert "device_drop" in keep and skipped == {"vdc": "fixed by the unit's design"}
    with pytest.raises(ValueError, match="unknown parameter 'nope'"):
        usable_candidates(NOM, ("r0", "nope"))


def test_a_design_can_start_a_candidate_where_it_is_known_roughly(tmp_path: Path) -> None:
    path = _file(tmp_path, "comparator_period: 1.0e-5\ncalibrate:\n  device_drop: 2.0\n")
    d = load_design(path)
    assert d.params.device_drop == 2.0 and "device_drop" in d.candidates
    assert set(d.fixed) == {"comparator_period"}
    d = load_design(_file(tmp_path, "calibrate: [lvdt_quant]\n", "b.yaml"), candidates=("r0",))
    assert d.candidates == ("r0", "lvdt_quant") and d.fixed == {}
    assert load_design(None).candidates == CANDIDATES and load_design(None).params == NOM


@pytest.mark.parametrize("text, message", [
    ("vdc: 270\ncalibrate: [vdc]\n", r"vdc: both fixed \(a value\) and under calibrate"),
    ("calibrate: 3\n", r"calibrate: a list of parameter names or a mapping"),
    ("calibrate:\n  device_drop: abc\n", r"calibrate: device_drop: 'abc' is not a number"),
    ("calibrate:\n  vcd: 2\n", r"vcd: unknown key \(did you mean vdc\?\)"),
    ("vdc: abc\n", r"vdc: 'abc' is not a number"),
])
def test_bad_designs_are_refused_naming_the_key(tmp_path: Path, text: str, message: str
                                               ) -> None:
    with pytest.raises(ValueError, match=message):
        load_design(_file(tmp_path, text))
