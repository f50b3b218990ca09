"""EMA HF/LF simulators: physics, fault signatures, identifiability, API, bad input.

Every physics test asserts a number. Simulations are shared through module-scoped fixtures so
the whole file stays fast (one HF run ≈ 0.03 s after compilation).
"""
from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mfdi_core.ema import (
    FAULT_NAMES,
    MODEL_VERSION,
    N_FAULTS,
    EMAParameters,
    SimulationResult,
    default_parameters,
    get_manoeuvre,
    kernels,
    list_manoeuvres,
    parameter_hash,
    physical_parameters,
    simulate,
    simulate_batch,
    validate_fault_batch,
    validate_fault_vector,
)
from mfdi_core.ema import hf as hf_mod
from mfdi_core.ema.faults import FAULT_SIGNATURES
from mfdi_core.ema.manoeuvre import command_samples
from mfdi_core.ema.signal import rms

REPO = Path(__file__).resolve().parents[2]
DEG = math.pi / 180.0

#: Documented tolerances [A] (also in docs/models.md and docs/performance.md).
HF_LF_NOMINAL_RMS_BOUND_A = 0.30     # measured 0.24 A (docs/models.md §7: ≈ 0.2 A)
DT_HALVING_RMS_TOL_A = 0.15          # 1 µs vs 0.5 µs, measured 0.11 A (ripple-aliasing floor)
POWER_BALANCE_TOL = 0.02


def _k(**kw: float) -> np.ndarray:
    k = np.zeros(N_FAULTS)
    for name, v in kw.items():
        k[FAULT_NAMES.index(name)] = v
    return k


@pytest.fixture(scope="module")
def nominal_hf() -> SimulationResult:
    return simulate(np.zeros(7), fidelity="hf", diagnostics=True)


@pytest.fixture(scope="module")
def nominal_lf() -> SimulationResult:
    return simulate(np.zeros(7), fidelity="lf", diagnostics=True)


@pytest.fixture(scope="module")
def ecc_reference() -> SimulationResult:
    return simulate(_k(eccentricity=0.5), fidelity="hf", diagnostics=True)


@pytest.fixture(scope="module")
def single_faults() -> dict[str, SimulationResult]:
    out = {}
    for name in FAULT_NAMES:
        k = _k(**{name: 0.5})
        if name == "eccentricity_phase":
            k[5] = 0.5
        out[name] = simulate(k, fidelity="hf", diagnostics=True)
    return out


# --------------------------------------------------------------------------------------
# physics
# --------------------------------------------------------------------------------------
def test_step_reaches_5deg_within_025s_and_holds() -> None:
    res = simulate(np.zeros(7), manoeuvre="step")
    deg = res.position / DEG
    outside = np.nonzero(np.abs(deg - 5.0) > 0.1)[0]
    t_settle = res.t[outside[-1]] + 0.5 / 2000.0
    step_time = get_manoeuvre("step").param("step_time_s")
    assert t_settle - step_time <= 0.25, f"settled {t_settle - step_time:.3f} s after the step"
    after = deg[res.t > step_time + 0.25]
    assert np.max(np.abs(after - 5.0)) <= 0.1          # holds until the end (0.6 s)
    print(f"settling time into 5±0.1°: {t_settle - step_time:.3f} s after the step; "
          f"max |error| after: {np.max(np.abs(after - 5.0)):.4f}°")


def test_default_manoeuvre_within_01deg_before_sine(nominal_hf: SimulationResult) -> None:
    deg = nominal_hf.position / DEG
    window = (nominal_hf.t > 0.22) & (nominal_hf.t < 0.25)
    assert np.max(np.abs(deg[window] - 5.0)) <= 0.1


def test_phase_currents_respect_limit_plus_band(nominal_hf: SimulationResult,
                                                single_faults: dict) -> None:
    p = default_parameters()
    for res in [nominal_hf, *single_faults.values()]:
        d = res.diagnostics
        bound = p.i_max + 0.5 * p.hyst_band + d["max_step_current_change_a"]
        assert d["peak_phase_current_a"] <= bound, (res.k, d["peak_phase_current_a"], bound)
        assert np.max(np.abs(res.phase_currents)) <= p.i_max + 0.5 * p.hyst_band
    # the limit is actually reached during the slew (so the check is not vacuous)
    assert nominal_hf.diagnostics["peak_phase_current_a"] > p.i_max


def test_power_balance_closes(nominal_hf: SimulationResult, single_faults: dict) -> None:
    """E_in (DC bus) = copper losses + air-gap mechanical work ∫Tm ωm + Δ magnetic energy."""
    for res in [nominal_hf, single_faults["short_circuit_a"], single_faults["eccentricity"]]:
        d = res.diagnostics
        residual = (d["energy_in_j"] - d["energy_copper_j"] - d["energy_mech_j"]
                    - d["energy_magnetic_end_j"])
        assert d["energy_in_j"] > 10.0
        assert d["energy_mech_j"] > 5.0
        assert abs(residual) / d["energy_in_j"] < POWER_BALANCE_TOL
    print(f"nominal power balance residual: {residual / d['energy_in_j']:.2e}")


def test_phase_currents_sum_to_zero(nominal_hf: SimulationResult) -> None:
    assert np.max(np.abs(nominal_hf.phase_currents.sum(axis=1))) < 1e-9


def test_dt_halving_converges(nominal_hf: SimulationResult) -> None:
    fine = simulate(np.zeros(7), dt=0.5e-6)
    d_i = rms(fine.current - nominal_hf.current)
    d_pos = np.max(np.abs(fine.position - nominal_hf.position)) / DEG
    print(f"dt 1 µs → 0.5 µs: RMS ΔI = {d_i:.3f} A, max Δθ = {d_pos:.4f}°")
    assert d_i < DT_HALVING_RMS_TOL_A
    assert d_pos < 0.01


def test_k_zero_is_exactly_nominal(nominal_hf: SimulationResult) -> None:
    p = default_parameters()
    phys = physical_parameters(np.zeros(7), p)
    assert np.array_equal(phys.r, [p.r0] * 3)
    assert np.array_equal(phys.ind, [p.l0] * 3)
    assert np.array_equal(phys.ke, [p.ke0] * 3)
    assert (phys.zeta, phys.phi, phys.fs, phys.fd, phys.backlash) == (
        0.0, 0.0, p.fs0, p.fd0, p.backlash0)
    # the kernel fed directly with the nominal parameters gives bit-identical outputs
    nominal_phys = dataclasses.replace(phys, r=np.full(3, p.r0), ind=np.full(3, p.l0),
                                       ke=np.full(3, p.ke0))
    man = get_manoeuvre("default")
    sps = 500
    raw = hf_mod.run(nominal_phys, p, command_samples(man, 1e-6, man.n_samples * sps), 1e-6,
                     sps, man.n_samples)
    assert np.array_equal(raw["current"], nominal_hf.current)


def test_each_fault_direction_and_minimum(nominal_hf: SimulationResult, single_faults: dict,
                                          ecc_reference: SimulationResult) -> None:
    for name, res in single_faults.items():
        sig = FAULT_SIGNATURES[name]
        ref = ecc_reference if name == "eccentricity_phase" else nominal_hf
        change = rms(res.current - ref.current)
        print(f"{name:20s} ΔI_rms = {change:.3f} A (min {sig['min_rms_change_a']})")
        assert change >= sig["min_rms_change_a"], name
        if sig["metric"] == "mean_abs":
            delta = np.mean(np.abs(res.current)) - np.mean(np.abs(ref.current))
            assert np.sign(delta) == sig["direction"] and abs(delta) > 0.05, (name, delta)


def test_k7_has_no_effect_without_eccentricity(nominal_hf: SimulationResult) -> None:
    for fid in ("hf", "lf"):
        a = simulate(_k(eccentricity_phase=0.7), fidelity=fid)
        b = nominal_hf if fid == "hf" else simulate(np.zeros(7), fidelity="lf")
        assert np.array_equal(a.current, b.current)
        assert np.array_equal(a.position, b.position)


def test_hf_lf_nominal_agreement(nominal_hf: SimulationResult,
                                 nominal_lf: SimulationResult) -> None:
    d = rms(nominal_hf.current - nominal_lf.current)
    d_pos = np.max(np.abs(nominal_hf.position - nominal_lf.position)) / DEG
    print(f"nominal HF–LF: RMS ΔI = {d:.3f} A, max Δθ = {d_pos:.4f}°")
    assert d < HF_LF_NOMINAL_RMS_BOUND_A
    assert d_pos < 0.05


def test_lf_follows_faults_like_hf(single_faults: dict, nominal_hf: SimulationResult,
                                   nominal_lf: SimulationResult) -> None:
    """Same k → same physics: the LF's own fault effect is of the HF's size (±50 %)."""
    for name in ("friction", "short_circuit_b"):
        lf = simulate(_k(**{name: 0.5}), fidelity="lf")
        d_lf = rms(lf.current - nominal_lf.current)
        d_hf = rms(single_faults[name].current - nominal_hf.current)
        assert 0.5 * d_hf < d_lf < 1.5 * d_hf, (name, d_hf, d_lf)


def test_hall_speed_option_tracks() -> None:
    """The Hall-edge speed observer (hall_speed = 1) closes the loop and reaches the step."""
    p = dataclasses.replace(default_parameters(), hall_speed=1.0)
    res = simulate(np.zeros(7), manoeuvre="step", params=p)
    assert abs(res.position[-1] / DEG - 5.0) < 0.15


def test_jacobian_nonzero_and_condition_number() -> None:
    """Finite-difference sensitivity of I to every k_i at incipient points (identifiability).

    I is smoothed over 5 ms (10 samples, as docs/models.md §7) so that the comparison is not
    dominated by the hysteresis-ripple aliasing; each column (forward step h = 0.1) must exceed both
    0.015 A RMS and the "switching-chaos floor" of the same component (the change caused by
    a 1e-7 perturbation, non-zero where the discontinuous friction / dead-zone logic flips).
    """
    def smooth(x: np.ndarray) -> np.ndarray:
        return np.convolve(x, np.ones(10) / 10, mode="valid")

    points = [np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.2, 0.3]),
              np.array([0.05, 0.2, 0.0, 0.1, 0.05, 0.3, 0.6])]
    h = 0.1
    for k0 in points:
        eye = np.eye(7)
        K = [k0] + [k0 + h * eye[i] for i in range(7)] + [k0 + 1e-7 * eye[i] for i in range(7)]
        runs = simulate_batch(np.array(K), workers=1)
        base = smooth(runs[0].current)
        jac = np.column_stack([(smooth(r.current) - base) / h for r in runs[1:8]])
        change = np.sqrt(np.mean(jac * jac, axis=0)) * h
        floor = np.array([rms(smooth(r.current) - base) for r in runs[8:]])
        cond = np.linalg.cond(jac)
        print(f"k0={k0}: RMS change per +0.1 [A] = {np.array2string(change, precision=3)}, "
              f"floor = {np.array2string(floor, precision=3)}, cond(J) = {cond:.1f}")
        assert np.all(change > 0.015), change
        assert np.all(change > floor), (change, floor)
        assert np.isfinite(cond) and cond < 1e3


# --------------------------------------------------------------------------------------
# API, batch, determinism, noise, cache
# --------------------------------------------------------------------------------------
def test_result_shapes_and_metadata(nominal_hf: SimulationResult,
                                    nominal_lf: SimulationResult) -> None:
    man = get_manoeuvre("default")
    assert man.key == "default@1" and man.n_samples == 1200
    assert np.allclose(nominal_hf.t, man.time_grid())
    for res, fid in ((nominal_hf, "hf"), (nominal_lf, "lf")):
        assert res.fidelity == fid and res.manoeuvre == "default@1"
        for arr in (res.current, res.position, res.position_command, res.motor_torque):
            assert arr.shape == (1200,) and np.all(np.isfinite(arr))
        assert res.wall_time_s > 0 and res.model_version == MODEL_VERSION
    assert nominal_hf.phase_currents.shape == (1200, 3)
    assert nominal_lf.phase_currents is None
    # the monitored current is the contract signal ½Σ|i|·sign(Tm), box-averaged, so its
    # magnitude is at least the average of |phase currents| combination's lower bound
    assert np.allclose(nominal_hf.position_command,
                       np.convolve(man.command(np.arange(600000) * 1e-6),
                                   np.ones(500) / 500, mode="valid")[::500], atol=1e-12)


def test_manoeuvres_registry() -> None:
    assert {"default@1", "chirp@1", "step@1"} <= set(list_manoeuvres())
    m = get_manoeuvre("default")
    assert m.command(0.01) == 0.0 and abs(m.command(0.1) - 5 * DEG) < 1e-15
    assert abs(m.command(0.375) - 8 * DEG) < 1e-12
    c = get_manoeuvre("chirp@1")
    assert c.n_samples == 2000 and len(c.time_grid()) == 2000
    res = simulate(np.zeros(7), manoeuvre="chirp", fidelity="lf")
    assert res.current.shape == (2000,)
    moving = res.position[res.t > 0.1] / DEG
    assert np.ptp(moving) > 2.0 and np.max(np.abs(moving)) < 5.0   # the chirp moves the surface


def test_batch_is_deterministic_and_equals_one_by_one() -> None:
    K = np.array([[0.2, 0, 0, 0, 0, 0, 0], [0, 0.3, 0.1, 0, 0, 0.4, 0.25],
                  [0, 0, 0, 0.2, 0.2, 0, 0]])
    batch = simulate_batch(K, fidelity="lf", workers=2)
    single = [simulate(k, fidelity="lf") for k in K]
    assert len(batch) == 3
    for b, s in zip(batch, single, strict=True):
        assert np.array_equal(b.current, s.current) and np.array_equal(b.k, s.k)
    hf_batch = simulate_batch(K[:2], fidelity="hf", workers=2)
    assert np.array_equal(hf_batch[1].current, simulate(K[1]).current)


def test_noise_is_seeded(nominal_hf: SimulationResult) -> None:
    a = simulate(np.zeros(7), noise_std=0.05, seed=3)
    b = simulate(np.zeros(7), noise_std=0.05, seed=3)
    c = simulate(np.zeros(7), noise_std=0.05, seed=4)
    assert np.array_equal(a.current, b.current) and not np.array_equal(a.current, c.current)
    assert 0.04 < rms(a.current - nominal_hf.current) < 0.06
    assert np.array_equal(a.position, nominal_hf.position)
    assert 0.04 < rms(a.phase_currents - nominal_hf.phase_currents) < 0.06


def test_parameters_yaml_roundtrip_and_hash(tmp_path: Path) -> None:
    p = default_parameters()
    path = tmp_path / "p.yaml"
    p.to_yaml(path)
    q = EMAParameters.from_yaml(path)
    assert q == p and parameter_hash(q) == parameter_hash(p)
    h = parameter_hash(p)
    assert len(h) == 64 and int(h, 16) >= 0
    assert parameter_hash(dataclasses.replace(p, r0=1.3)) != h
    for f in dataclasses.fields(EMAParameters):
        assert f.metadata["unit"] and f.metadata["tag"] in ("[A]", "[C]", "[R]")
    # same hash in another process (stable, not Python's salted hash)
    out = subprocess.run([sys.executable, "-c", "from mfdi_core.ema import parameter_hash, "
                          "default_parameters as d; print(parameter_hash(d()))"],
                         capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == h


def test_compile_cache_found_by_second_process(nominal_hf: SimulationResult) -> None:
    code = textwrap.dedent("""
        import time, numpy as np
        t0 = time.perf_counter()
        from mfdi_core.ema import simulate, kernels
        simulate(np.zeros(7)); simulate(np.zeros(7), fidelity="lf")
        hits = sum(kernels.hf_kernel.stats.cache_hits.values())
        hits += sum(kernels.lf_kernel.stats.cache_hits.values())
        misses = sum(kernels.hf_kernel.stats.cache_misses.values())
        print(hits, misses, time.perf_counter() - t0)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO,
                         check=True)
    hits, misses, secs = out.stdout.split()
    print(f"second process: cache hits {hits}, misses {misses}, import + first HF + LF run "
          f"{float(secs):.2f} s")
    assert int(hits) >= 2 and int(misses) == 0
    assert float(secs) < 10.0


def test_cli_simulate(tmp_path: Path) -> None:
    from mfdi_core.cli import main
    out, png = tmp_path / "run.npz", tmp_path / "run.png"
    rc = main(["simulate", "--fidelity", "lf", "--k", "0.3,0,0,0,0,0,0", "--manoeuvre",
               "default", "--out", str(out), "--plot", str(png)])
    assert rc == 0 and png.stat().st_size > 10_000
    data = np.load(out)
    assert data["current"].shape == (1200,) and str(data["fidelity"]) == "lf"
    assert np.allclose(data["k"], [0.3, 0, 0, 0, 0, 0, 0])
    assert main(["simulate", "--k", "0.3,0,0"]) == 2
    assert main(["simulate", "--manoeuvre", "nope"]) == 2


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("k, match", [
    ([0.1] * 6, "length 7"),
    ([0.1] * 8, "length 7"),
    ([0, 0, math.nan, 0, 0, 0, 0], r"k\[2\].*short_circuit_a.*\[0, 1\]"),
    ([0, 0, 0, 0, 0, math.inf, 0], r"k\[5\].*eccentricity.*\[0, 1\]"),
    ([-0.1, 0, 0, 0, 0, 0, 0], r"k\[0\].*friction.*\[0, 1\]"),
    ([0, 1.5, 0, 0, 0, 0, 0], r"k\[1\].*backlash.*\[0, 1\]"),
    (["a"] * 7, "numeric"),
])
def test_bad_fault_vector(k: list, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        validate_fault_vector(k)
    with pytest.raises(ValueError, match=match.replace("k\\[", "k\\[")):
        simulate(k)


def test_bad_fault_batch() -> None:
    with pytest.raises(ValueError, match=r"shape \(n >= 1, 7\)"):
        validate_fault_batch(np.zeros((3, 6)))
    with pytest.raises(ValueError, match=r"K\[1, 6\].*eccentricity_phase.*\[0, 1\]"):
        validate_fault_batch([[0] * 7, [0] * 6 + [2.0]])
    with pytest.raises(ValueError, match=r"K\[0, 3\]"):
        simulate_batch([[0, 0, 0, math.nan, 0, 0, 0]])


def test_unknown_manoeuvre() -> None:
    with pytest.raises(ValueError, match=r"unknown manoeuvre 'nope'.*default@1"):
        get_manoeuvre("nope")
    with pytest.raises(ValueError, match="known"):
        simulate(np.zeros(7), manoeuvre="default@9")


@pytest.mark.parametrize("fid, dt, match", [
    ("hf", 0.0, r"finite and in \(0, "),
    ("hf", -1e-6, r"finite and in \(0, "),
    ("lf", math.nan, r"finite and in \(0, "),
    ("hf", 2e-5, r"unstable.*allowed range \(0, 1.85e-05\]"),
    ("lf", 2.5e-4, r"unstable.*allowed range \(0, 0.000111\]"),
    ("hf", 0.7e-6, "divide the output interval"),
])
def test_bad_time_step(fid: str, dt: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        simulate(np.zeros(7), fidelity=fid, dt=dt)


def test_unstable_dt_depends_on_shorts() -> None:
    # 10 µs is fine nominally for HF's limit (18.5 µs) but not with two heavily shorted phases
    with pytest.raises(ValueError, match="unstable"):
        simulate([0, 0, 1, 1, 0, 0, 0], dt=1e-5)
    assert kernels.P_FIELDS  # the parameter vector is defined next to the kernels


def test_bad_parameter_files(tmp_path: Path) -> None:
    text = default_parameters().to_yaml()
    partial = tmp_path / "partial.yaml"   # a key left out keeps its nominal value
    partial.write_text("\n".join(ln for ln in text.splitlines() if not ln.startswith("kt:")))
    assert EMAParameters.from_yaml(partial) == default_parameters()
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text(text + "flux_capacitor: 1.21\n")
    with pytest.raises(ValueError, match=r"flux_capacitor: unknown key"):
        EMAParameters.from_yaml(unknown)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("r0: 1.2", "r0: -1.2"))
    with pytest.raises(ValueError, match=r"r0: -1.2 is outside the allowed range \(0.0, \+inf\)"):
        EMAParameters.from_yaml(bad)
    word = tmp_path / "word.yaml"
    word.write_text(text.replace("l0: 0.0025", "l0: big"))
    with pytest.raises(ValueError, match="l0: 'big' is not a number"):
        EMAParameters.from_yaml(word)
    with pytest.raises(ValueError, match="mapping"):
        EMAParameters.from_dict([1, 2])  # type: ignore[arg-type]
    sci = tmp_path / "sci.yaml"        # '2.5e-3' (no dot) is a YAML 1.1 string: still accepted
    sci.write_text(text.replace("l0: 0.0025", "l0: 2.5e-3"))
    assert EMAParameters.from_yaml(sci).l0 == 2.5e-3
