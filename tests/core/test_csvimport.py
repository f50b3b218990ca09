"""Bench CSV → bag (``mfdi bag from-csv``): format, the contract formula for I, box averaging,
column mapping, and bad input (one error line naming file and problem, no bag left behind).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mfdi_core.bags import csvimport, rosbag
from mfdi_core.bags.manoeuvres import bag_manoeuvres
from mfdi_core.cli import main as cli_main

BAGS = Path(__file__).resolve().parents[2] / "bags"
HEADER = "time,phase_a,phase_b,phase_c,torque_sign,position_command,position"


def _write(path: Path, rows: np.ndarray, header: str = HEADER) -> Path:
    np.savetxt(path, rows, delimiter=",", header=header, comments="", fmt="%.9g")
    return path


def _rows(n: int = 400, rate: float = 4000.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / rate
    ph = rng.normal(size=(n, 3))
    tm = rng.normal(size=n)
    return np.column_stack([t, ph, tm, np.sin(t), np.cos(t)])


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = cli_main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_formula_and_box_average(tmp_path):
    rows = _rows(n=403, rate=4000.0)  # 2 rows per output sample at 2 kHz, 1 row left over
    _write(tmp_path / "a.csv", rows)
    (man,) = csvimport.read_csv(tmp_path / "a.csv", 2000.0)
    i_rows = 0.5 * np.abs(rows[:, 1:4]).sum(axis=1) * np.sign(rows[:, 4])
    assert man.averaged_rows == 2 and man.dropped_rows == 1
    assert man.equivalent_current.shape == (201,)
    np.testing.assert_allclose(man.equivalent_current, i_rows[:402].reshape(201, 2).mean(1),
                               atol=1e-7)
    np.testing.assert_allclose(man.phase_currents, rows[:402, 1:4].reshape(201, 2, 3).mean(1),
                               atol=1e-7)
    np.testing.assert_allclose(man.time_s, rows[:402:2, 0], atol=1e-9)


def test_equivalent_current_column_and_column_mapping(tmp_path):
    rows = _rows(n=100, rate=2000.0)
    header = "t_s,ia,ib,ic,i_eq,cmd,lvdt"
    _write(tmp_path / "b.csv", rows, header)
    cols = csvimport.parse_columns(["time=t_s,phase_a=ia,phase_b=ib,phase_c=ic",
                                    "equivalent_current=i_eq,position_command=cmd,position=lvdt"])
    (man,) = csvimport.read_csv(tmp_path / "b.csv", 2000.0, cols)
    np.testing.assert_allclose(man.equivalent_current, rows[:, 4], atol=1e-7)  # as given
    np.testing.assert_allclose(man.position, rows[:, 6], atol=1e-7)


def test_manoeuvre_id_column_splits(tmp_path):
    rows = _rows(n=200, rate=2000.0)
    mids = np.repeat([5, 6], 100)
    _write(tmp_path / "c.csv", np.column_stack([rows, mids]), HEADER + ",manoeuvre_id")
    chunks = csvimport.csv_to_chunks(tmp_path / "c.csv", 2000.0, chunk_size=40)
    assert sorted({c.manoeuvre_id for c in chunks}) == [5, 6]
    assert {c.total_samples for c in chunks} == {100}


def test_example_csv_to_bag_matches_model(tmp_path, capsys):
    """The committed example converts and its I agrees with the model it was simulated from."""
    from mfdi_core.ema import simulate

    truth = json.loads((BAGS / "samples.json").read_text())["example_bench.csv"]
    code, out, err = _cli(capsys, "bag", "from-csv", str(BAGS / "example_bench.csv"),
                          "--sample-rate", "2000", "--out", str(tmp_path / "bench"))
    assert code == 0, err
    assert "1200 samples" in out
    (man,) = bag_manoeuvres(tmp_path / "bench").complete
    assert man.manoeuvre == "default@1" and man.n_samples == 1200
    # the same run as the CSV (its 10 kHz grid, its switching realisation), box-averaged to
    # 2 kHz as the importer does: agreement to the sensor noise
    import dataclasses

    from mfdi_core.ema import get_manoeuvre

    grid = dataclasses.replace(get_manoeuvre("default"), output_rate_hz=truth["rate_hz"])
    ref = simulate(truth["k"], fidelity="hf", manoeuvre=grid,
                   realisation=truth.get("realisation", 0))
    ref_i = ref.current.reshape(1200, -1).mean(axis=1)
    rms = float(np.sqrt(np.mean((man.equivalent_current - ref_i) ** 2)))
    assert rms < 0.1 * float(np.sqrt(np.mean(ref_i ** 2)))
    # I from 10 kHz samples of the phases (½Σ|i|·sign Tm, then box-averaged) differs from the
    # model's I averaged over 1 µs steps where the ripple crosses zero: ≈ 0.065 A measured,
    # so the bound is 0.1 A (3× the sensor noise was the bound when the samples had 0.05 A)
    assert rms < 0.1, rms


def _assert_failed(capsys, tmp_path, csv: Path, *needles: str) -> None:
    out_bag = tmp_path / "out"
    code, out, err = _cli(capsys, "bag", "from-csv", str(csv), "--sample-rate", "2000",
                          "--out", str(out_bag))
    assert code != 0
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert str(csv) in lines[0]
    for needle in needles:
        assert needle in lines[0], lines[0]
    assert not out_bag.exists()
    assert [p.name for p in tmp_path.iterdir()] == [csv.name]  # no partial bag either


def test_missing_columns(tmp_path, capsys):
    rows = _rows(n=50, rate=2000.0)[:, [0, 1, 2, 3, 5, 6]]
    csv = _write(tmp_path / "m.csv", rows, "time,phase_a,phase_b,phase_c,position_command,x")
    _assert_failed(capsys, tmp_path, csv, "missing column", "'position'", "torque sign")


def test_non_numeric_cell(tmp_path, capsys):
    csv = _write(tmp_path / "n.csv", _rows(n=50, rate=2000.0))
    lines = csv.read_text().splitlines()
    cells = lines[8].split(",")
    cells[2] = "abc"
    lines[8] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")
    _assert_failed(capsys, tmp_path, csv, f"{csv}:9", "non-numeric", "'abc'", "phase_b")


def test_non_monotonic_time(tmp_path, capsys):
    rows = _rows(n=50, rate=2000.0)
    rows[20, 0] = rows[18, 0]
    csv = _write(tmp_path / "t.csv", rows)
    _assert_failed(capsys, tmp_path, csv, f"{csv}:22", "time", "increas")


def test_missing_file_and_rate_mismatch(tmp_path, capsys):
    _assert_failed(capsys, tmp_path,
                   _write(tmp_path / "r.csv", _rows(n=50, rate=3000.0)),
                   "not an integer multiple")
    code, _, err = _cli(capsys, "bag", "from-csv", str(tmp_path / "none.csv"),
                        "--sample-rate", "2000", "--out", str(tmp_path / "o"))
    assert code != 0 and "none.csv: file not found" in err and not (tmp_path / "o").exists()


def test_existing_output_is_not_overwritten(tmp_path, capsys):
    csv = _write(tmp_path / "ok.csv", _rows(n=100, rate=2000.0))
    (tmp_path / "out").mkdir()
    code, _, err = _cli(capsys, "bag", "from-csv", str(csv), "--sample-rate", "2000",
                        "--out", str(tmp_path / "out"))
    assert code != 0 and "already exists" in err
    assert list((tmp_path / "out").iterdir()) == []
    assert rosbag.BagError.__mro__[1] is ValueError


@pytest.mark.parametrize("spec", ["phase_a", "nosuch=ia", "time="])
def test_bad_columns_spec(spec):
    with pytest.raises(csvimport.CsvError, match="--columns"):
        csvimport.parse_columns(spec)
