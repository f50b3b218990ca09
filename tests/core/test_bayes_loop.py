"""The MFBO loop on the benchmark functions of docs/mfbo.md §4, budget accounting and bad input."""
import numpy as np
import pytest

from mfdi_core.bayes.benchfuncs import BENCHMARKS, get_benchmark
from mfdi_core.bayes.loop import MFBO, default_n_init
from mfdi_core.parallel import map_ordered

#: (benchmark, budget in HF-equivalent evaluations)
CASES = [("forrester", 20.0), ("currin", 25.0), ("borehole", 40.0)]
SEEDS = range(5)


def cost_to_reach(name: str, method: str, budget: float, seed: int, q: int = 1) -> float:
    """HF-equivalent cost when an HF value within 1 % of f* is first seen (inf if never)."""
    b = get_benchmark(name)
    # the loop stops at the target: the cost to reach it is what is compared
    r = MFBO(b.levels, b.bounds, method=method, budget=budget, costs=b.costs, seed=seed, q=q,
             target=b.f_opt + 0.01 * abs(b.f_opt), n_random=250, n_inner=128, n_nodes=6).run()
    top = len(b.levels) - 1
    for h in r.history:
        if h["ok"] and h["fidelity"] == top and b.within(h["value"]):
            return h["spent"]
    return np.inf


def _reach(args: tuple) -> float:
    return cost_to_reach(*args)


def test_benchmark_optima_are_the_recomputed_values():
    for b in BENCHMARKS.values():
        assert b.levels[-1](b.x_opt[None])[0] == pytest.approx(b.f_opt, abs=1e-4)
    from scipy.optimize import minimize_scalar

    r = minimize_scalar(lambda x: BENCHMARKS["forrester"].levels[1](np.array([[x]]))[0],
                        bounds=(0.6, 0.9), method="bounded")
    assert r.x == pytest.approx(0.757249, abs=1e-4)
    assert BENCHMARKS["borehole"].levels[1](BENCHMARKS["borehole"].bounds[:, 1][None])[0] > 7.8197


@pytest.mark.parametrize("name,budget", CASES)
@pytest.mark.parametrize("q", [1, 2])
def test_multifidelity_methods_beat_ego_on_benchmarks(name, budget, q):
    runs = [(name, m, budget, s, q) for m in ("ego", "mfei", "nm-mfei") for s in SEEDS]
    res = dict(zip([(r[1], r[3]) for r in runs], map_ordered(_reach, runs, workers=2),
                   strict=True))
    ego = [res[("ego", s)] for s in SEEDS]
    for method in ("mfei", "nm-mfei"):
        costs = [res[(method, s)] for s in SEEDS]
        assert sum(np.isfinite(costs)) >= 4, (method, costs)
        assert np.median(costs) < np.median(ego), (method, costs, ego)


def test_budget_counts_initial_design_and_failures():
    b = get_benchmark("forrester")
    calls = {"n": 0}

    def flaky_hf(x):
        calls["n"] += 1
        y = b.levels[1](x)
        return np.where(np.arange(len(y)) == 0, np.nan, y) if calls["n"] == 3 else y

    r = MFBO([b.levels[0], flaky_hf], b.bounds, method="mfei", budget=8.0, costs=b.costs,
             seed=0).run()
    n_lf, n_hf = r.evaluations
    assert r.spent == pytest.approx(0.1 * n_lf + n_hf)
    assert r.stop_reason == "budget" and r.spent >= 8.0
    assert n_lf >= default_n_init(1, 2)[0]
    init = [h for h in r.history if h["phase"] == "init"]
    assert len(init) == sum(default_n_init(1, 2))
    assert init[-1]["spent"] == pytest.approx(0.1 * 6 + 3)


@pytest.mark.parametrize("bad", ["nan", "raise", "wrong", "timeout"])
def test_failed_evaluations_are_recorded_and_loop_continues(bad):
    import time

    b = get_benchmark("forrester")
    state = {"n": 0}

    def hf(x):
        state["n"] += 1
        if state["n"] == 2:
            if bad == "nan":
                return np.full(len(x), np.nan)
            if bad == "raise":
                raise RuntimeError("solver diverged")
            if bad == "wrong":
                return np.zeros(len(x) + 1)
            time.sleep(0.5)
        return b.levels[1](x)

    r = MFBO([b.levels[0], hf], b.bounds, method="mfei", budget=7.0, costs=b.costs, seed=0,
             timeout_s=0.2 if bad == "timeout" else None).run()
    failed = [h for h in r.history if not h["ok"]]
    assert failed and r.failed_evaluations[1] == len(failed)
    assert all(h["error"] for h in failed)
    assert r.value is not None and r.stop_reason == "budget"


def test_bad_arguments_raise_clear_errors():
    b = get_benchmark("forrester")
    with pytest.raises(ValueError, match="unknown method"):
        MFBO(b.levels, b.bounds, method="sgd")
    with pytest.raises(ValueError, match="budget"):
        MFBO(b.levels, b.bounds, budget=0)
    with pytest.raises(ValueError, match="levels"):
        MFBO(b.levels[-1:], b.bounds, method="mfei")
    with pytest.raises(ValueError, match="costs"):
        MFBO(b.levels, b.bounds, costs=[1.0, -1.0])


def test_four_level_forrester_runs_and_uses_cheap_levels():
    b = get_benchmark("forrester_avt4")
    r = MFBO(b.levels, b.bounds, method="mfei", budget=10.0, costs=b.costs, seed=0).run()
    assert r.value <= b.f_opt + 0.01 * abs(b.f_opt)
    assert sum(r.evaluations[:3]) > r.evaluations[3]


def test_refinement_is_reported_separately():
    b = get_benchmark("currin")
    r = MFBO(b.levels, b.bounds, method="ego", budget=8.0, costs=b.costs, seed=1,
             refine_evals=15).run()
    assert r.refine_evaluations == 15
    assert r.refined_value <= r.value
    assert sum(h["phase"] == "refine" for h in r.history) == 15


def test_noisy_objective_reports_the_posterior_mean_minimiser():
    """Plug-in rule (Picheny et al. 2013): on a noisy objective the final estimate is the
    sampled point of least posterior mean, which is nearer the optimum on average than the
    luckiest observation."""
    from mfdi_core.bayes.loop import EvalOutcome

    def noisy(seed):
        rng = np.random.default_rng(seed)

        def f(X):
            X = np.atleast_2d(X)
            return EvalOutcome((X[:, 0] - 0.3) ** 2 * 10 + 0.5 * rng.normal(size=len(X)),
                               [None] * len(X))
        return f

    d_post, d_best = [], []
    for seed in range(6):
        r = MFBO([noisy(seed)], np.array([[0.0, 1.0]]), method="ego", budget=25, seed=seed,
                 fit_noise=True, n_random=200).run()
        assert r.posterior_x is not None and r.posterior_value is not None
        top = [h["x"] for h in r.history if h["ok"]]
        assert any(np.allclose(r.posterior_x, x) for x in top)  # a sampled point
        d_post.append(abs(r.posterior_x[0] - 0.3))
        d_best.append(abs(r.x[0] - 0.3))
    assert np.median(d_post) <= np.median(d_best)


def test_benchmark_ranges_and_variants_for_the_range_target():
    """f_max (recomputed) bounds a dense random sample; target = f* + 1 % of the range."""
    rng = np.random.default_rng(0)
    for b in BENCHMARKS.values():
        u = rng.random((20000, b.dim))
        y = b.levels[-1](b.bounds[:, 0] + u * (b.bounds[:, 1] - b.bounds[:, 0]))
        assert np.max(y) <= b.f_max + 1e-5 and np.min(y) >= b.f_opt - 1e-5, b.name
        from scipy.optimize import minimize

        lo, hi = b.bounds[:, 0], b.bounds[:, 1]
        def neg(v, b=b, lo=lo, hi=hi):
            return -b.levels[-1]((lo + v * (hi - lo))[None])[0]

        res = minimize(neg, u[np.argmax(y)], method="L-BFGS-B", bounds=[(0.0, 1.0)] * b.dim)
        assert -res.fun == pytest.approx(b.f_max, abs=1e-4 * (b.f_max - b.f_opt)), b.name
        assert b.target() == pytest.approx(b.f_opt + 0.01 * (b.f_max - b.f_opt))
    x = np.array([[0.3]])
    f = BENCHMARKS["forrester_m5"]
    assert f.levels[0](x)[0] == pytest.approx(0.5 * f.levels[1](x)[0] + 10 * (0.3 - 0.5) - 5)
    assert BENCHMARKS["forrester"].levels[0](x)[0] == pytest.approx(f.levels[0](x)[0] + 10)
    p = BENCHMARKS["park91a"]
    xp = np.array([[0.4, 0.3, 0.2, 0.6]])
    hf = p.levels[1](xp)[0]
    assert hf == pytest.approx(0.2 * (np.sqrt(1 + (0.3 + 0.04) * 0.6 / 0.16) - 1)
                               + (0.4 + 1.8) * np.exp(1 + np.sin(0.2)))
    assert p.levels[0](xp)[0] == pytest.approx((1 + np.sin(0.4) / 10) * hf - 0.8 + 0.09 + 0.04
                                               + 0.5)


def test_charged_decisions_enter_the_measured_costs():
    """With ``charge_decisions`` λ_l = m_l + d̄ (model time per level-l point plus the mean
    decision time per chosen point) and spent = (model + decision time) / λ_L; with an LF
    model far cheaper than the decision, LF then costs a sizeable share of HF and the same
    budget buys fewer iterations."""
    import time

    b = get_benchmark("forrester")

    def hf(x):
        time.sleep(5e-3 * len(x))
        return b.levels[1](x)

    levels = [b.levels[0], hf]
    plain = MFBO(levels, b.bounds, method="mfei", budget=12.0, seed=0).run()
    charged = MFBO(levels, b.bounds, method="mfei", budget=12.0, seed=0,
                   charge_decisions=True).run()
    # the accounting identity, from the run's own records
    model = np.zeros(2)
    for h in charged.history:
        model[h["fidelity"]] += h["model_time_s"]
    decision = sum(o["fit_s"] + o["acq_s"] for o in charged.overhead)
    chosen = sum(1 for h in charged.history if h["phase"] == "search")
    assert charged.iterations == len(charged.overhead) == chosen > 0
    lam = model / np.asarray(charged.evaluations) + decision / chosen
    np.testing.assert_allclose(charged.costs, lam, rtol=1e-6)
    assert charged.spent == pytest.approx((model.sum() + decision) / lam[1], rel=1e-6)
    assert charged.spent >= 12.0 and charged.stop_reason == "budget"
    # the decision (milliseconds) dwarfs the LF model (microseconds): LF is no longer ~free
    assert plain.costs[0] / plain.costs[1] < 0.05 < charged.costs[0] / charged.costs[1]
    assert charged.iterations < plain.iterations
    # fixed costs are what they say
    fixed = MFBO(levels, b.bounds, method="mfei", budget=6.0, seed=0, costs=b.costs,
                 charge_decisions=True).run()
    assert fixed.costs == pytest.approx(list(b.costs))
    assert fixed.spent == pytest.approx(0.1 * fixed.evaluations[0] + fixed.evaluations[1])


def test_option_groups_and_flat_keywords_are_the_same_run():
    """Options given as groups or as the flat keywords every caller uses give the same run;
    a keyword of no group is refused by name."""
    from mfdi_core.bayes.loop import SearchOptions, StopOptions, SurrogateOptions

    b = get_benchmark("forrester")
    flat = MFBO(b.levels, b.bounds, method="mfei", budget=30.0, costs=b.costs, seed=2, q=2,
                n_random=100, refit_growth=0.0, max_iter=3).run()
    grouped = MFBO(b.levels, b.bounds, method="mfei", budget=30.0, costs=b.costs, seed=2,
                   search=SearchOptions(q=2, n_random=100),
                   surrogate=SurrogateOptions(refit_growth=0.0),
                   stop=StopOptions(max_iter=3)).run()
    assert [h["x"] for h in flat.history] == [h["x"] for h in grouped.history]
    assert flat.stop_reason == grouped.stop_reason == "max_iter"
    with pytest.raises(TypeError, match="n_randoms"):
        MFBO(b.levels, b.bounds, n_randoms=10)
    with pytest.raises(ValueError, match="q must be"):
        MFBO(b.levels, b.bounds, search=SearchOptions(q=2), q=0)


def test_one_strategy_class_per_method_behind_one_interface():
    """Each method is a SelectionStrategy; a pick is a point of the unit box at a level the
    method may query (EGO: the top level only), and a batch holds q distinct picks."""
    from mfdi_core.bayes.strategies import STRATEGIES, Pick, SelectionStrategy

    b = get_benchmark("currin")
    assert tuple(STRATEGIES) == ("ego", "mfei", "nm-mfei")
    for method, cls in STRATEGIES.items():
        assert issubclass(cls, SelectionStrategy) and cls.name == method
        opt = MFBO(b.levels, b.bounds, method=method, budget=30.0, costs=b.costs, seed=0,
                   n_random=100, n_inner=32, n_nodes=4, max_iter=1)
        assert type(opt.strategy) is cls
        opt.run()
        model, _ = opt.schedule.model_for(opt.data, 2)
        picks = opt.strategy.select_batch(model, opt.data, opt.costs(), 2)
        assert len(picks) == 2 and all(isinstance(p, Pick) for p in picks)
        for p in picks:
            assert p.u.shape == (2,) and np.all((p.u >= 0) & (p.u <= 1))
            assert p.level in ((0,) if method == "ego" else (0, 1))
            assert p.value >= 0 and p.ei_top >= 0
        assert not np.allclose(picks[0].u, picks[1].u)
