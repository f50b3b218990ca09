"""Unit calibration: mfdi_core.fdi.calibration, mfdi_core.fdi.unit and ``mfdi calibrate``."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mfdi_core.bags import bagfile
from mfdi_core.bags.calibration import MAX_HELD_OUT_RATIO, refusals
from mfdi_core.bags.stream import chunk_signal
from mfdi_core.cli import main
from mfdi_core.compression import load_map
from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema import simulate
from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.fdi import in_process_local_stage
from mfdi_core.fdi.calibration import calibrate
from mfdi_core.fdi.identifiability import observe
from mfdi_core.fdi.parameter_model import deviation_bounds
from mfdi_core.fdi.parameter_selection import select_identifiable
from mfdi_core.fdi.unit import check_map_parameters, load_unit, unit_files

NOM = default_parameters()
#: The unit of the test: back-EMF −3 %, hinge load +4 % (what the healthy current pins at
#: nominal) and phase resistance +5 % (weakly seen: the current loop hides most of R).
UNIT = dataclasses.replace(NOM, ke0=NOM.ke0 * 0.97, hinge_hq=NOM.hinge_hq * 1.04,
                           r0=NOM.r0 * 1.05)
CANDIDATES = ("r0", "ke0", "jm", "efficiency", "hinge_hq")
T0 = 1_735_689_600 * 10**9


def _bag(path, faults, params=NOM):
    """A bag of one simulated HF manoeuvre per fault vector (ids 1, 2, …; own realisations)."""
    chunks = []
    for i, k in enumerate(faults):
        sim = simulate(np.asarray(k, float), params=params, realisation=300 + i,
                       noise_std=0.02, seed=400 + i)
        chunks += chunk_signal(sim, 50, manoeuvre_id=i + 1, start_ns=T0 + i * 10**9)
    bagfile.write_chunks(path, chunks)
    return path


def test_selection_drops_the_weak_and_the_confounded():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2, 400))
    J = np.column_stack([a, b, 1.001 * a + 0.01 * rng.normal(size=400), 1e-3 * b])
    sel = select_identifiable(J, np.full(400, 0.1), ("p", "q", "p_twin", "weak"),
                              max_rel_sd=0.02, max_corr=0.9)
    assert len(sel.kept) == 2 and "q" in sel.kept and "weak" not in sel.kept
    assert "Cramér–Rao" in sel.dropped["weak"]
    assert ("p" in sel.dropped) != ("p_twin" in sel.dropped)   # one of the twins stays
    # the correlation rule alone (no sd limit): the twin goes, naming its partner
    sel = select_identifiable(J[:, :3], np.full(400, 0.1), ("p", "q", "p_twin"),
                              max_rel_sd=1e9, max_corr=0.9)
    gone = next(iter(sel.dropped))
    assert len(sel.kept) == 2 and "correlation" in sel.dropped[gone] and "q" in sel.kept


def test_deviation_bounds_respect_the_parameter_ranges():
    lo, hi = deviation_bounds(NOM, ("efficiency", "ke0"))
    assert lo.tolist() == [-0.5, -0.5]
    assert NOM.efficiency * (1 + hi[0]) <= 1.0 and hi[1] == 0.5
    with pytest.raises(ValueError, match="unknown parameter"):
        deviation_bounds(NOM, ("nope",))


def test_calibrated_unit_is_recovered_and_diagnoses_as_well_as_the_nominal_one():
    """4 healthy manoeuvres of a perturbed unit; each calibrated
    parameter within 3 of its reported sd; a friction fault on that unit diagnosed with the
    calibrated set at least as accurately as on the nominal unit with the nominal set; without
    calibration the adequacy check fires."""
    obs = FullSignal.of("default", ("current",))
    Y = np.array([observe(simulate(np.zeros(7), params=UNIT, realisation=50 + i,
                                   noise_std=0.02, seed=70 + i), obs) for i in range(4)])
    cal = calibrate(Y, obs, candidates=CANDIDATES, workers=2)
    # selection at nominal keeps ke0 and hinge_hq; the score test at the estimate adds r0
    # back (its +5 % leaves a residual the others cannot absorb); jm and efficiency stay
    assert set(cal.names) == {"ke0", "hinge_hq", "r0"}
    assert "added back" in cal.selection.dropped["r0"]
    assert "correlation" in cal.selection.dropped["jm"]     # jm and ke0 look alike in I
    for name, value in cal.values().items():
        truth = getattr(UNIT, name)
        assert abs(value - truth) <= 3 * cal.sd()[name], (name, value, truth, cal.sd()[name])
    assert cal.chi2_ratio < 1.1 < cal.chi2_start / cal.dof  # 0.98 vs 35 measured
    for n in ("jm", "efficiency"):
        assert getattr(cal.params, n) == getattr(NOM, n)

    full = FullSignal.of("default")
    k = np.array([0.2, 0, 0, 0, 0, 0, 0.0])
    out = {}
    for label, unit, model in (("calibrated", UNIT, cal.params), ("nominal", NOM, NOM),
                               ("uncalibrated", UNIT, NOM)):
        y = observe(simulate(k, params=unit, realisation=999, noise_std=0.02, seed=998), full)
        stage = in_process_local_stage(full, params=model, sensor_sd=0.02, max_evals=130,
                                       jacobian_runs=2, final_jacobian_runs=3, workers=2)
        fit, _, _ = stage.run(y, [np.zeros(7)], seed=1)
        out[label] = (np.abs(fit.k - k)[:6].max(), fit.adequacy["chi2_ratio"],
                      fit.adequacy["p_value"])
    assert out["calibrated"][0] <= out["nominal"][0] + 0.01, out
    assert out["calibrated"][2] > 1e-3, out                 # the models explain the data
    assert out["uncalibrated"][2] < 1e-6 and out["uncalibrated"][1] > out["calibrated"][1]


def test_calibrate_command_on_the_bench_bag_and_the_mismatch_refusal(tmp_path, capsys):
    out = tmp_path / "unit.yaml"
    # two candidates leave chi2/nu 3.35 on this unit (above the default 3: refused)
    rc = main(["calibrate", "--bag", "bags/bench_unit", "--out", str(out), "--candidates",
               "ke0,hinge_hq", "--map-samples", "12", "--workers", "2",
               "--max-chi2-ratio", "5"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "calibrated 2 of 2 parameters from 6 healthy manoeuvres" in text
    params = EMAParameters.from_yaml(out)                   # the existing loader, unchanged
    head = out.read_text(encoding="utf-8").splitlines()
    assert head[0].startswith("# mfdi unit calibration") and any("ke0:" in h and "+-" in h
                                                                 for h in head[:5])
    files = unit_files(out)
    side = json.loads(files["calibration"].read_text(encoding="utf-8"))
    assert side["parameter_hash"] == parameter_hash(params)
    assert set(side["calibrated"]) == {"ke0", "hinge_hq"}
    assert side["noise"]["sensor_noise"] > 0
    # the phases' commutation timing is left over: a significant healthy baseline, applied
    base = side["baseline"]
    assert base["applied"] and base["p_value"] < 1e-3 and base["chi2_ratio"]["phase"] > 10
    assert base["manoeuvres"] == 6 and len(base["discrepancy"]["phase_b"]) == 1200
    assert "healthy baseline: applied" in text
    # the unit's zero of the fault laws: a fused diagnosis of the same healthy manoeuvres
    zero = side["zero_point"]
    assert set(zero["zero"]) == set(zero["sd"]) == {"friction", "backlash"}
    assert all(0.0 <= v < 1.0 for v in zero["zero"].values())
    assert all(0.0 < v < 1.0 for v in zero["sd"].values()), zero   # finite, measured
    assert "6 healthy manoeuvres" in zero["source"] and zero["chi2_ratio"] < 3
    assert "zero of the fault laws: friction" in text
    assert any(h.startswith("# zero of the fault laws") for h in head)
    emap = load_map(files["map"])
    assert emap.params_hash == parameter_hash(params)
    unit = load_unit(out)                                   # the map beside the YAML
    assert unit.map_path == str(files["map"]) and unit.sensor_sd == side["noise"]["sensor_noise"]
    assert unit.baseline is not None and unit.baseline.manoeuvres == 6
    # diagnose --params adds its model discrepancy to the noise and says so;
    # --subtract-baseline subtracts it instead; --no-baseline uses neither (global stage only)
    quick = ["diagnose", "--bag", "bags/bench_unit", "--params", str(out), "--local", "none",
             "--budget", "3", "--costs", "0.01,0.1"]
    capsys.readouterr()
    assert main(quick) == 0
    text = capsys.readouterr().out
    assert "model discrepancy added to the noise (sd current" in text
    assert "friction and backlash against the unit's zero (friction" in text
    assert "healthy baseline not subtracted" in text
    assert main(quick + ["--subtract-baseline"]) == 0
    assert "healthy baseline subtracted" in capsys.readouterr().out
    assert main(quick + ["--no-baseline", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["unit"]["baseline"]["applied"] is False
    assert doc["unit"]["discrepancy"]["applied"] is False
    assert doc["unit"]["baseline"]["why"] == "--no-baseline" and len(doc["results"]) == 6
    assert doc["unit"]["zero_point"]["zero"] == zero["zero"]
    assert unit.zero_point is not None and unit.zero_point.to_dict()["sd"] == zero["sd"]
    for flag in ("--no-zero-point", "--subtract-baseline"):  # the zero was read unsubtracted
        assert main(quick + [flag, "--json", "--ids", "1"]) == 0
        assert json.loads(capsys.readouterr().out)["unit"]["zero_point"] is None
    # a map of other parameters is refused, by the library and by the command line
    with pytest.raises(ValueError, match="parameter mismatch"):
        check_map_parameters(emap, None)
    rc = main(["diagnose", "--bag", "bags/bench_unit", "--params", str(out), "--map",
               "mfdi_core/data/encoding_map_default.json"])
    err = capsys.readouterr().err
    assert rc == 2 and "parameter mismatch" in err and len(err.strip().splitlines()) == 1
    rc = main(["diagnose", "--bag", "bags/bench_unit", "--map", str(files["map"])])
    assert rc == 2 and "parameter mismatch" in capsys.readouterr().err
    # build-map --params records the unit's hash; identify --params refuses the shipped map
    rebuilt = tmp_path / "rebuilt.map.json"
    assert main(["build-map", "--params", str(out), "--samples", "12", "--workers", "2",
                 "--out", str(rebuilt)]) == 0
    assert load_map(rebuilt).params_hash == parameter_hash(params)
    capsys.readouterr()
    rc = main(["identify", "--k", "0.2,0,0,0,0,0,0", "--params", str(out), "--map",
               "mfdi_core/data/encoding_map_default.json", "--local", "none"])
    assert rc == 2 and "parameter mismatch" in capsys.readouterr().err
    other = tmp_path / "other.yaml"
    NOM.to_yaml(other)
    rc = main(["diagnose", "--bag", "bags/bench_unit", "--params", str(other)])
    assert rc == 2 and "no encoding map for the unit" in capsys.readouterr().err


def test_calibration_says_no_to_a_faulted_recording(tmp_path, capsys):
    """A faulted recording (three manoeuvres, friction 0.5, backlash 0.4) does not calibrate
    into a unit file: exit 1, nothing written, the reasons on stderr; --force writes it, marked
    as forced (also a single manoeuvre, whose reason is then recorded); a healthy recording of
    the same profile is accepted."""
    quick = ["--candidates", "fd0,efficiency,ke0", "--no-map", "--no-baseline", "--workers", "2"]
    faulted = _bag(tmp_path / "faulted_bag", [[0.5, 0.4, 0, 0, 0, 0, 0]] * 3)
    out = tmp_path / "x.yaml"
    rc = main(["calibrate", "--bag", str(faulted), "--out", str(out), *quick])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert not out.exists() and not unit_files(out)["calibration"].exists()
    assert "refused" in err and "not written" in err and "3 healthy manoeuvres" in err
    assert "adequacy fails: chi2/nu" in err or "at a bound" in err
    rc = main(["calibrate", "--bag", str(faulted), "--out", str(out), "--force", *quick])
    captured = capsys.readouterr()
    assert rc == 0 and "FORCED" in captured.out
    assert out.read_text(encoding="utf-8").startswith("# FORCED (--force)")
    side = json.loads(unit_files(out)["calibration"].read_text(encoding="utf-8"))
    assert side["forced"] and side["fit"]["chi2_ratio"] > 3 or any(
        "bound" in why for why in side["forced"])
    EMAParameters.from_yaml(out)                            # a forced file still loads
    one = tmp_path / "one.yaml"
    rc = main(["calibrate", "--bag", "bags/friction_backlash", "--out", str(one), "--force",
               *quick])
    captured = capsys.readouterr()
    assert rc == 0 and "FORCED" in captured.out
    side = json.loads(unit_files(one)["calibration"].read_text(encoding="utf-8"))
    assert any(why.startswith("1 manoeuvre: at least 2") for why in side["forced"])
    assert side["fit"]["held_out_chi2_ratio"] == []         # nothing to hold out
    # three healthy manoeuvres of the same profile: accepted, each checked held out
    bag = _bag(tmp_path / "healthy_bag", [np.zeros(7)] * 3)
    healthy = tmp_path / "healthy.yaml"
    rc = main(["calibrate", "--bag", str(bag), "--out", str(healthy), *quick])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert healthy.exists() and "FORCED" not in healthy.read_text(encoding="utf-8")
    assert "zero of the fault laws: not measured (no map (--no-map))" in captured.out
    assert "held-out adequacy chi2/n per manoeuvre" in healthy.read_text(encoding="utf-8")
    side = json.loads(unit_files(healthy)["calibration"].read_text(encoding="utf-8"))
    assert side["forced"] == [] and side["fit"]["chi2_ratio"] < 3
    held = side["fit"]["held_out_chi2_ratio"]
    assert len(held) == 3 and max(held) < MAX_HELD_OUT_RATIO
    assert side["fit"]["held_out_manoeuvre_ids"] == [1, 2, 3]


def test_a_single_manoeuvre_is_refused_before_any_run(tmp_path, capsys):
    """One manoeuvre cannot measure its noise nor be checked on another: refused at once, for
    a faulted and for a healthy one alike, with what to do; nothing is written."""
    for bag in ("bags/friction_backlash", "bags/nominal"):
        out = tmp_path / "one.yaml"
        rc = main(["calibrate", "--bag", bag, "--out", str(out), "--workers", "2"])
        captured = capsys.readouterr()
        assert rc == 1, captured.err
        assert not out.exists() and not unit_files(out)["calibration"].exists()
        assert not unit_files(out)["map"].exists()
        assert "1 manoeuvre: at least 2 healthy manoeuvres" in captured.err
        assert "record more manoeuvres" in captured.err and "--force" in captured.err
        assert "HF runs" not in captured.err + captured.out       # refused before fitting


def test_held_out_check_finds_the_one_faulted_manoeuvre():
    """Three healthy manoeuvres and one with a 0.12 short circuit: the calibration's own
    χ²/ν stays low (the faulted manoeuvre inflates the measured scatter it is judged by), the
    held-out check names that manoeuvre; four healthy ones pass it."""
    obs = FullSignal.of("default", ("current",))
    short = np.array([0, 0, 0.12, 0, 0, 0, 0.0])
    def runs(ks):
        return np.array([observe(simulate(k, realisation=50 + i, noise_std=0.02, seed=70 + i),
                                 obs) for i, k in enumerate(ks)])
    quick = {"candidates": ("ke0", "hinge_hq"), "workers": 2}
    healthy = calibrate(runs([np.zeros(7)] * 4), obs, **quick)
    assert len(healthy.held_out) == 4 and max(healthy.held_out) < MAX_HELD_OUT_RATIO
    assert refusals(healthy) == []
    mixed = calibrate(runs([np.zeros(7)] * 3 + [short]), obs, **quick)
    assert mixed.chi2_ratio < 3                              # the in-sample check passes it
    assert mixed.held_out[3] > 2 * max(mixed.held_out[:3])
    why = refusals(mixed)
    assert len(why) == 1 and why[0].startswith("held-out adequacy fails")
    assert "manoeuvre(s) no. 4: " in why[0] and "no. 1: " not in why[0]


def test_a_model_that_switches_more_than_the_unit_is_refused():
    """A unit whose comparators have half the hysteresis band ripples less than the model;
    calibrated without the band, the model's switching noise at the estimate exceeds the
    manoeuvres' measured scatter (switching plus sensor noise): refused, with both numbers."""
    obs = FullSignal.of("default", ("current",))
    unit = dataclasses.replace(NOM, hyst_band=NOM.hyst_band * 0.5)
    Y = np.array([observe(simulate(np.zeros(7), params=unit, realisation=50 + i,
                                   noise_std=0.02, seed=70 + i), obs) for i in range(3)])
    cal = calibrate(Y, obs, candidates=("ke0", "hinge_hq"), workers=2)
    assert cal.switching_sd["current"] > 1.1 * cal.reference_sd["current"]
    why = [w for w in refusals(cal) if "scatters more than the manoeuvres" in w]
    assert len(why) == 1 and "current: model" in why[0] and "against measured" in why[0]
