"""The unit's healthy baseline (the bench unit's model-form discrepancy): mfdi_core.fdi.baseline."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mfdi_core.bags.stream import CompletedManoeuvre, local_values
from mfdi_core.compression.channels import FullSignal
from mfdi_core.ema import simulate
from mfdi_core.ema.manoeuvre import get_manoeuvre
from mfdi_core.ema.params import default_parameters, parameter_hash
from mfdi_core.fdi import in_process_local_stage
from mfdi_core.fdi.baseline import SIGNIFICANCE_P, HealthyBaseline, estimate_baseline
from mfdi_core.fdi.unit import load_unit

NOM = default_parameters()
RATE = 1.0 / get_manoeuvre("default").sample_interval_s
#: A model-form error no EMA parameter expresses: the phase-A current sensor reads 3 % high.
GAIN_A = 1.03


def _manoeuvre(k, realisation: int, gain_a: float = 1.0, params=NOM) -> CompletedManoeuvre:
    r = simulate(np.asarray(k, float), params=params, realisation=realisation, noise_std=0.02,
                 seed=realisation + 7)
    ph = np.array(r.phase_currents, float)
    ph[:, 0] *= gain_a
    return CompletedManoeuvre(manoeuvre_id=realisation, manoeuvre="default", sample_rate_hz=RATE,
                              phase_currents=ph, equivalent_current=np.array(r.current, float),
                              position_command=r.position_command, position=r.position,
                              stamp_ns=0)


def _fit(man: CompletedManoeuvre, share: float):
    full = FullSignal.of("default")
    stage = in_process_local_stage(full, params=NOM, sensor_sd=0.02, baseline_share=share,
                                   max_evals=130, jacobian_runs=2, final_jacobian_runs=3,
                                   workers=2)
    fit, _, _ = stage.run(local_values(man, full), [np.zeros(7)], seed=1)
    return fit


def test_the_baseline_takes_out_a_model_form_error_and_keeps_the_fault():
    """Healthy runs with a phase-sensor gain error: the baseline is significant on the phases,
    not on I; an independent manoeuvre fails adequacy as recorded and passes it corrected, and a
    friction fault on the same unit is still found after the correction."""
    base = estimate_baseline([_manoeuvre(np.zeros(7), 60 + i, GAIN_A) for i in range(4)], NOM,
                             workers=2)
    assert base.applied and base.p_value < SIGNIFICANCE_P
    ratio = base.chi2_ratio()
    assert ratio["phase"] > 1.5 and ratio["current"] < 1.3, ratio  # 2.3 and 1.05 measured
    assert base.share == pytest.approx(1 / 4 + 1 / base.model_runs)
    healthy = _manoeuvre(np.zeros(7), 990, GAIN_A)
    raw, corrected = _fit(healthy, 0.0), _fit(base.correct(healthy), base.share)
    assert raw.adequacy["p_value"] < 1e-6, raw.adequacy
    assert corrected.adequacy["p_value"] > 1e-3, corrected.adequacy
    hi = corrected.k[:6] + 1.96 * corrected.k_std[:6]
    assert np.all(hi < 0.1), (corrected.k, corrected.k_std)
    k = np.array([0.2, 0, 0, 0, 0, 0, 0.0])
    fault = _fit(base.correct(_manoeuvre(k, 991, GAIN_A)), base.share)
    assert abs(fault.k[0] - 0.2) <= max(0.02, 3 * fault.k_std[0]), (fault.k, fault.k_std)
    # a sensor-gain error scales with the current, so under a fault δ is not quite the healthy
    # one: χ²/ν 1.09 measured (p 1e-4, the test sees it); the healthy one uncorrected: 1.49
    assert fault.adequacy["chi2_ratio"] < 1.2 < raw.adequacy["chi2_ratio"], fault.adequacy


def test_parameters_that_explain_the_healthy_runs_leave_no_baseline():
    base = estimate_baseline([_manoeuvre(np.zeros(7), 70 + i) for i in range(4)], NOM, workers=2)
    assert not base.applied and base.p_value >= SIGNIFICANCE_P, base.summary()
    assert "not applied" in base.summary()


def _small_baseline(**changes) -> HealthyBaseline:
    n = get_manoeuvre("default").n_samples
    d = {c: np.full(n, 0.1) for c in ("current", "phase_a", "phase_b", "phase_c")}
    b = HealthyBaseline(manoeuvre="default", sample_rate_hz=RATE, discrepancy=d,
                        variance={"current": 1e-3, "phase": 1e-3}, manoeuvres=6, model_runs=64,
                        chi2={"current": 1e4, "phase": 3e4}, dof={"current": n, "phase": 3 * n},
                        applied=True, parameter_hash=parameter_hash(NOM))
    return dataclasses.replace(b, **changes)


def test_correct_subtracts_every_channel_and_refuses_another_profile():
    b = _small_baseline()
    man = _manoeuvre(np.zeros(7), 5)
    out = b.correct(man)
    assert np.allclose(out.equivalent_current, man.equivalent_current - 0.1)
    assert np.allclose(out.phase_currents, man.phase_currents - 0.1)
    assert out is not man and not np.allclose(man.equivalent_current, out.equivalent_current)
    with pytest.raises(ValueError, match="baseline is of manoeuvre 'default' at"):
        b.correct(dataclasses.replace(man, manoeuvre="step"))
    with pytest.raises(ValueError, match="at 1000 Hz"):
        b.correct(dataclasses.replace(man, sample_rate_hz=1000.0))
    with pytest.raises(ValueError, match="samples"):
        b.correct(dataclasses.replace(man, equivalent_current=man.equivalent_current[:-1]))
    back = HealthyBaseline.from_dict(json.loads(json.dumps(b.to_dict())))
    assert back.summary() == b.summary() and np.allclose(back.discrepancy["phase_b"], 0.1)
    bad = b.to_dict()
    del bad["discrepancy"]["phase_c"]
    with pytest.raises(ValueError, match="missing or malformed entry 'phase_c'"):
        HealthyBaseline.from_dict(bad)
    with pytest.raises(ValueError, match="at least 2 manoeuvres"):
        estimate_baseline([man], NOM)


def test_load_unit_applies_only_a_significant_baseline_of_its_own_parameters(tmp_path):
    """The unit's side-car decides; the diagnosis says why a baseline was not used."""
    import shutil

    src = "config/units/bench_unit"
    for ext in (".yaml", ".map.json"):
        shutil.copy(src + ext, tmp_path / ("u" + ext))
    doc = json.loads(open(src + ".calibration.json", encoding="utf-8").read())
    side = tmp_path / "u.calibration.json"
    unit = load_unit(src + ".yaml")
    assert unit.baseline is not None and unit.baseline.applied      # the bench unit's
    assert unit.baseline_summary()["applied"] is True
    assert unit.baseline_summary(applied=False)["why"] == "--no-baseline"
    for change, why in (({"applied": False}, "not significant"),
                        ({"parameter_hash": "0" * 64}, "other parameters")):
        d = dict(doc, baseline=dict(doc["baseline"], **change))
        side.write_text(json.dumps(d), encoding="utf-8")
        u = load_unit(tmp_path / "u.yaml")
        assert u.baseline is None and why in u.baseline_summary()["why"]
    broken = dict(doc, baseline=dict(doc["baseline"], discrepancy={}))
    side.write_text(json.dumps(broken), encoding="utf-8")
    with pytest.raises(ValueError, match="u.calibration.json: healthy baseline: missing"):
        load_unit(tmp_path / "u.yaml")
    side.write_text(json.dumps(dict(doc, baseline=None)), encoding="utf-8")
    assert "no healthy baseline" in load_unit(tmp_path / "u.yaml").baseline_note
    assert load_unit().baseline is None
