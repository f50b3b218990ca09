"""``mfdi diagnose --bag`` offline: one result per good manoeuvre, bad ones listed with reasons
(plumbing with a stub diagnoser and the real encoding map), and the real Diagnoser recovering
the documented fault of a committed sample bag.
"""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml

from mfdi_core.bags import bagfile
from mfdi_core.bags import commands as bag_commands
from mfdi_core.bags.diagnosis import diagnose_bag
from mfdi_core.bags.info import bag_info
from mfdi_core.bags.manoeuvres import bag_manoeuvres
from mfdi_core.bags.stream import chunk_signal
from mfdi_core.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]

BAGS = Path(__file__).resolve().parents[2] / "bags"
SAMPLES = json.loads((BAGS / "samples.json").read_text())


class StubDiagnoser:
    """Records what it was asked; returns a fixed-shape result."""

    def __init__(self, encoding_map, **kwargs):
        self.kwargs = kwargs
        self.calls: list[np.ndarray] = []
        self.local_calls: list[np.ndarray | None] = []

    def diagnose(self, values, local_values=None):
        self.calls.append(np.asarray(values))
        self.local_calls.append(None if local_values is None else np.asarray(local_values))
        return SimpleNamespace(to_dict=lambda: {
            "names": ["friction"], "k": [0.1 * len(self.calls)], "discrepancy": 0.5,
            "method": self.kwargs["method"].upper(), "evaluations": [3, 1],
            "model_cost_s": 0.0, "elapsed_s": 0.01, "converged": True})


def _mixed_bag(path: Path) -> None:
    """Manoeuvre 1 good, 2 incomplete, 3 with a NaN chunk, 4 from a foreign manoeuvre, 5 with
    the map's manoeuvre but the wrong length (a 1100-sample default@1)."""
    from mfdi_core.ema import simulate

    sim = simulate([0.0] * 7, fidelity="lf")
    t0 = 1_735_689_600 * 10**9
    good = chunk_signal(sim, 50, manoeuvre_id=1, start_ns=t0)
    incomplete = chunk_signal(sim, 50, manoeuvre_id=2, start_ns=t0 + 10**9)[:-2]
    nan = chunk_signal(sim, 50, manoeuvre_id=3, start_ns=t0 + 2 * 10**9)
    nan[7].equivalent_current[0] = np.nan
    foreign = chunk_signal(sim, 50, manoeuvre_id=4, manoeuvre="other@2",
                           start_ns=t0 + 3 * 10**9)
    short = {"current": sim.current[:1100], "phase_currents": sim.phase_currents[:1100]
             if sim.phase_currents is not None else np.zeros((1100, 3)),
             "position_command": sim.position_command[:1100], "position": sim.position[:1100]}
    wrong_len = chunk_signal(short, 50, manoeuvre_id=5, sample_rate_hz=2000.0,
                             manoeuvre="default@1", start_ns=t0 + 4 * 10**9)
    bagfile.write_chunks(path, good + incomplete + nan + foreign + wrong_len)


def test_good_manoeuvres_diagnosed_bad_ones_listed(tmp_path):
    _mixed_bag(tmp_path / "mixed")
    made: list[StubDiagnoser] = []

    def factory(m, **kw):
        made.append(StubDiagnoser(m, **kw))
        return made[-1]

    diag = diagnose_bag(tmp_path / "mixed", diagnoser_factory=factory)
    assert [r["manoeuvre_id"] for r in diag.results] == [1]
    r = diag.results[0]
    assert r["method"] == "NM-MFEI" and r["samples"] == 1200 and r["map_id"]
    assert {"names", "k", "discrepancy", "evaluations", "elapsed_s"} <= set(r)
    reasons = {b.manoeuvre_id: b.reason for b in diag.rejected}
    assert sorted(reasons) == [2, 3, 4, 5]
    assert "incomplete" in reasons[2] and "1100 of 1200" in reasons[2]
    assert "non-finite" in reasons[3]
    assert "encoding map refused" in reasons[4] and "other@2" in reasons[4]
    assert "encoding map refused" in reasons[5]
    (stub,) = made
    stage = stub.kwargs.pop("local_stage")
    assert len(stub.calls) == 1 and stub.kwargs == {"method": "nm-mfei", "budget": None,
                                                    "seed": 0, "costs": None}
    # the default local stage compares the full I + phases A, B of the recording
    assert stage.observation.channels == ("current", "phase_a", "phase_b")
    assert stub.local_calls[0].shape == (3 * 1200,)


def test_a_unit_baseline_is_subtracted_and_a_manoeuvre_it_does_not_fit_is_rejected(tmp_path):
    from mfdi_core.compression import load_default_map
    from mfdi_core.fdi.baseline import HealthyBaseline

    _mixed_bag(tmp_path / "mixed")
    n = 1200
    ramp = np.linspace(0.0, 0.3, n)
    base = HealthyBaseline(
        manoeuvre="default", sample_rate_hz=2000.0,
        discrepancy={"current": ramp, "phase_a": ramp, "phase_b": -ramp, "phase_c": 0 * ramp},
        variance={"current": 1e-3, "phase": 1e-3}, manoeuvres=4, model_runs=64,
        chi2={"current": 1e4, "phase": 1e4}, dof={"current": n, "phase": 3 * n}, applied=True)
    made: list[StubDiagnoser] = []

    def factory(m, **kw):
        made.append(StubDiagnoser(m, **kw))
        return made[-1]

    diag = diagnose_bag(tmp_path / "mixed", diagnoser_factory=factory,
                                     baseline=base)
    assert [r["manoeuvre_id"] for r in diag.results] == [1]      # the good one still diagnosed
    reasons = {b.manoeuvre_id: b.reason for b in diag.rejected}
    assert "baseline is of manoeuvre 'default'" in reasons[4] and "other@2" in reasons[4]
    assert "baseline has 1200 samples, this manoeuvre 1100" in reasons[5]
    (stub,) = made
    raw = bag_manoeuvres(tmp_path / "mixed").complete[0]
    emap = load_default_map()
    assert np.allclose(stub.calls[0], emap.transform(raw.equivalent_current - ramp))
    local = stub.local_calls[0].reshape(3, n)
    assert np.allclose(local[1], raw.phase_currents[:, 0] - ramp)
    assert np.allclose(local[2], raw.phase_currents[:, 1] + ramp)
    assert stub.kwargs["local_stage"].noise.baseline_share == base.share


def test_fuse_diagnoses_one_health_state_together(tmp_path):
    """--fuse: the good manoeuvres of one key go to one diagnosis as M reference rows."""
    from mfdi_core.ema import simulate

    t0 = 1_735_689_600 * 10**9
    chunks = []
    for i in range(3):
        sim = simulate([0.1, 0, 0, 0, 0, 0, 0], realisation=i + 1)
        chunks += chunk_signal(sim, 50, manoeuvre_id=i + 1, start_ns=t0 + i * 10**9)
    bagfile.write_chunks(tmp_path / "three", chunks)
    made: list[StubDiagnoser] = []

    def factory(m, **kw):
        made.append(StubDiagnoser(m, **kw))
        return made[-1]

    diag = diagnose_bag(tmp_path / "three", diagnoser_factory=factory, fuse=True)
    (r,) = diag.results
    assert r["manoeuvre_ids"] == [1, 2, 3]
    (stub,) = made
    assert stub.calls[0].shape[0] == 3 and stub.local_calls[0].shape == (3, 3600)
    alone = diagnose_bag(tmp_path / "three", diagnoser_factory=factory,
                                      local="none")
    assert len(alone.results) == 3 and made[-1].kwargs["local_stage"] is None


def test_cli_json_and_exit_codes(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(bag_commands, "make_diagnoser", StubDiagnoser)
    _mixed_bag(tmp_path / "mixed")
    code = cli_main(["diagnose", "--bag", str(tmp_path / "mixed"), "--json",
                     "--method", "mfei"])
    out, _ = capsys.readouterr()
    assert code == 1  # results for the good manoeuvre, some rejected
    doc = json.loads(out)
    assert [r["manoeuvre_id"] for r in doc["results"]] == [1]
    assert doc["results"][0]["method"] == "MFEI"
    assert [b["manoeuvre_id"] for b in doc["rejected"]] == [2, 3, 4, 5]
    assert all(b["reason"] for b in doc["rejected"])

    code = cli_main(["diagnose", "--bag", str(BAGS / "nominal")])
    out, err = capsys.readouterr()
    assert code == 0 and "manoeuvre 1 (default@1)" in out and "friction" in out

    # nothing diagnosable: non-zero, one error line naming the bag
    only_bad = tmp_path / "bad"
    sim_chunks = bagfile.read_stator_chunks(BAGS / "nominal").chunks[:-1]
    bagfile.write_chunks(only_bad, sim_chunks)
    code = cli_main(["diagnose", "--bag", str(only_bad)])
    out, err = capsys.readouterr()
    assert code == 2
    (line,) = [x for x in err.splitlines() if "error" in x]
    assert str(only_bad) in line and "incomplete" in line


def test_sample_bags_match_their_documentation():
    names = [n for n in SAMPLES if not n.endswith(".csv")]
    assert len(names) == 4 and "nominal" in names
    total = sum(f.stat().st_size for n in names for f in (BAGS / n).iterdir())
    assert total < 5 * 2**20
    readme = (BAGS / "README.md").read_text()
    for name in names:
        truth = SAMPLES[name]
        info = bag_info(BAGS / name)
        assert info["custom_data"]["mfdi.true_k"] == json.dumps(truth["k"])
        (man,) = info["manoeuvres"]
        assert man["status"] == "complete" and man["manoeuvre_id"] == truth["manoeuvre_id"]
        assert name in readme and str(truth["seed"]) in readme


#: What the campaigns claim: median relative error e(k_i) <= 5 % for friction
#: and the three short circuits; backlash and eccentricity carry no accuracy claim and are not
#: asserted. One run on a noisy bag may have twice the median error on a faulted component, and
#: 0.05 absolute on a healthy one.
CLAIMED = (0, 2, 3, 4)
REL_TOL_PERCENT = 10.0
ABS_TOL_HEALTHY = 0.05
#: Fixed LF/HF seconds per evaluation (typical of the 2-core build machine: LF 0.005-0.014 s,
#: HF 0.05 s) so that the run is the same on any machine and under any load.
COSTS = (0.01, 0.05)


def test_diagnose_sample_bag_recovers_documented_fault():
    """The real Diagnoser (default method and budget) on a committed sample bag."""
    from mfdi_core.fdi.discrepancy import relative_error

    name = "friction_backlash"
    truth = np.asarray(SAMPLES[name]["k"])
    diag = diagnose_bag(BAGS / name, costs=COSTS)
    assert diag.rejected == [] and diag.problems == []
    (r,) = diag.results
    assert r["manoeuvre_id"] == SAMPLES[name]["manoeuvre_id"] and r["method"]
    k = np.asarray(r["k"])
    for i in CLAIMED:
        if truth[i] > 0:
            assert relative_error(truth[i:i + 1], k[i:i + 1])[0] <= REL_TOL_PERCENT, (i, k)
        else:
            assert abs(k[i] - truth[i]) <= ABS_TOL_HEALTHY, (i, k)


def test_measured_costs_run_the_nodes_global_stage_and_fixed_costs_the_diagnosers():
    """With measured costs the CLI's Diagnoser is the node's (its budget, decisions charged);
    with fixed costs the Diagnoser's own budget, nothing charged; an explicit budget wins."""
    from mfdi_core.bags.diagnosis import MEASURED_COST_BUDGET, make_diagnoser
    from mfdi_core.compression import load_default_map

    emap = load_default_map()
    measured = make_diagnoser(emap)
    node_defaults = yaml.safe_load((ROOT / "config" / "mfdi.yaml").read_text())
    node_budget = node_defaults["mfdi_diagnosis"]["ros__parameters"]["budget"]
    assert measured.budget == MEASURED_COST_BUDGET == node_budget
    assert measured.options == {"charge_decisions": True} and measured.costs is None
    fixed = make_diagnoser(emap, costs=(0.01, 0.05))
    assert fixed.budget == 60.0 and fixed.options == {} and fixed.costs == [0.01, 0.05]
    assert make_diagnoser(emap, budget=12.0).budget == 12.0
