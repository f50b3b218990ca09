"""Reduced identification campaign end to end: run, resume, summary, Fig. 5 analogue, CLI."""
import dataclasses
import json

import numpy as np
import pytest

from mfdi_core.cli import main
from mfdi_core.ema.params import EMAParameters, default_parameters, parameter_hash
from mfdi_core.fdi.campaign import load_runs, run_campaign
from mfdi_core.fdi.campaign_report import plot_campaign, summarize

OPTIONS = {"n_init": [6, 3], "costs": [0.25, 1.0], "n_random": 200, "n_inner": 64}


def test_reduced_campaign_end_to_end_and_resume(tmp_path):
    out = tmp_path / "camp"
    first = run_campaign(out, n_faults=3, seed=0, budget=6.0, workers=2, options=OPTIONS,
                         max_runs=4)
    assert len(first) == 4
    runs = run_campaign(out, n_faults=3, seed=0, budget=6.0, workers=2, options=OPTIONS)
    keys = [(r["fault"], r["method"]) for r in runs]
    assert len(keys) == 9 and len(set(keys)) == 9
    # resumed runs are the same as the ones already on disk (fixed costs: deterministic)
    again = {(r["fault"], r["method"]): r for r in load_runs(out)}
    for r in first:
        assert again[(r["fault"], r["method"])]["k_est"] == r["k_est"]
    for r in runs:
        assert len(r["e_k"]) == 7 and r["delta"] is not None and r["trace"]
        assert r["evaluations"][1] > 0
        np.testing.assert_allclose(r["trace"][-1][2], r["delta"])
    s = summarize(runs)
    assert set(s["methods"]) == {"ego", "mfei", "nm-mfei"} and s["n_faults"] == 3
    assert s["methods"]["ego"]["lf_evals_median"] == 0
    assert s["methods"]["mfei"]["lf_evals_median"] > 0
    assert s["methods"]["ego"]["speedup_wall_median"] == pytest.approx(1.0)
    summary = plot_campaign(out)
    assert (out / "fig_campaign.png").stat().st_size > 10_000
    assert "| nm-mfei |" in (out / "table.md").read_text()
    assert json.loads((out / "summary.json").read_text())["n_faults"] == summary["n_faults"]
    with pytest.raises(ValueError, match="another configuration"):
        run_campaign(out, n_faults=3, seed=1, budget=6.0, options=OPTIONS)


def test_campaign_cli_rejects_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["campaign", "--methods", "ego,bogus", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["campaign", "--budget", "0", "--out", str(tmp_path)])
    assert main(["plot-campaign", str(tmp_path / "empty")]) == 2
    assert "no finished runs" in capsys.readouterr().err


def test_campaign_on_a_calibrated_unit_uses_its_parameters(tmp_path, capsys):
    nominal = default_parameters()
    unit = tmp_path / "unit.yaml"
    dataclasses.replace(nominal, ke0=nominal.ke0 * 0.97).to_yaml(unit)
    assert main(["build-map", "--params", str(unit), "--samples", "12", "--workers", "2",
                 "--out", str(tmp_path / "unit.map.json")]) == 0
    # a map of other parameters is refused before any run, in one line
    capsys.readouterr()
    rc = main(["campaign", "--params", str(unit), "--map",
               "mfdi_core/data/encoding_map_default.json", "--faults", "1", "--methods", "ego",
               "--out", str(tmp_path / "foreign")])
    err = capsys.readouterr().err
    assert rc == 2 and "parameter mismatch" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "foreign" / "runs.jsonl").exists()
    # with the unit's own map (beside the YAML) the runs use the unit's parameters
    runs = run_campaign(tmp_path / "camp", n_faults=1, methods=["ego"], budget=6.0, workers=1,
                        options=OPTIONS, reference="same", params_path=str(unit))
    unit_hash = parameter_hash(EMAParameters.from_yaml(unit))
    assert len(runs) == 1 and runs[0]["k_est"] is not None
    assert runs[0]["params_hash"] == unit_hash != parameter_hash(nominal)
    config = json.loads((tmp_path / "camp" / "campaign.json").read_text())
    assert config["params_path"] == str(unit)
    with pytest.raises(ValueError, match="another configuration"):  # resume with other params
        run_campaign(tmp_path / "camp", n_faults=1, methods=["ego"], budget=6.0,
                     options=OPTIONS, reference="same")
