"""Multifidelity benchmark functions (docs/mfbo.md §4), vectorised, minimisation.

Every benchmark is a :class:`Benchmark` with ``levels`` ordered low → high fidelity, each a
callable ``(n, d) -> (n,)``, its box, default costs and the known HF optimum (recomputed values
of docs/mfbo.md §4, re-asserted in the tests). Variants are pinned by name:

* ``forrester`` — Forrester, Sóbester & Keane (2008) 2-level: f_H = (6x−2)² sin(12x−4),
  f_L = 0.5 f_H + 10(x − 0.5) **+ 5** (their C = −5; also Emukit's ``forrester_low``).
  f* = −6.020740 at x* = 0.757249. Costs [0.1, 1] [A].
* ``forrester_m5`` — the same 2-level pair with the LF variant f_L = 0.5 f_H + 10(x − 0.5)
  **− 5** (the AVT-331 sign; the variant of the BoTorch peer figures). Costs [0.1, 1].
* ``forrester_avt4`` — AVT-331 4-level set (arXiv 2204.07867; smt-optim avt311): f1 uses **− 5**,
  f2 = 0.75 f_H + 5(x − 0.5) − 2, f3 = (5.5x − 2.5)² sin(12x − 4), f4 = f_H. Costs
  [0.01, 0.1, 0.3, 1] [A] (the published cost table is not available).
* ``currin`` — Currin et al. (1988) HF and the Xiong et al. (2013) LF (mean of four shifted HF
  values, x2 − 0.05 clipped at 0), **minimised**: min 1.18041 at (0, 1) (mf2's ``x_opt`` is the
  maximiser 13.7987). Costs [0.1, 1] [A].
* ``park91a`` — Park (1991) a: f_H = x1/2 (sqrt(1 + (x2 + x3²) x4 / x1²) − 1)
  + (x1 + 3 x4) exp(1 + sin x3), with the Xiong et al. (2013) LF
  f_L = (1 + sin(x1)/10) f_H − 2 x1 + x2² + x3² + 0.5; x1 clipped at 1e-8 as in mf2.
  Infimum 0 at x1 → 0, x4 = 0 (2.7e-8 at the clip; recomputed), max 25.5893 at (1, 1, 1, 1).
  Costs [0.1, 1] [A].
* ``park91b`` — Park (1991) b: f_H = (2/3) e^{x1+x2} − x4 sin x3 + x3, f_L = 1.2 f_H − 1.
  Min 2/3 at x1 = x2 = x3 = 0. Costs [0.1, 1] [A].
* ``borehole`` — Xiong et al. (2013) / mf2 borehole, 8-D, f_L with 2π→5 and 1→1.5.
  Min 7.8197 at (0.05, 5e4, 63070, 990, 63.1, 820, 1680, 9855). Costs [0.1, 1] [A].

``f_max`` is the HF maximum on the box (recomputed by differential evolution: Forrester 15.8297
at x = 1, Currin 13.7987, Park91a 25.5893, Park91b 5.9260, Borehole 309.5756), so that
:meth:`Benchmark.target` can state the criterion "within 1 % of the function's range
above the global optimum": f ≤ f* + 0.01 (f_max − f*).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Benchmark:
    """A multifidelity test problem (minimisation)."""

    name: str
    levels: tuple[Callable[[np.ndarray], np.ndarray], ...]
    bounds: np.ndarray
    costs: tuple[float, ...]
    f_opt: float
    x_opt: np.ndarray
    notes: str = field(default="")
    f_max: float = field(default=float("nan"))

    @property
    def dim(self) -> int:
        return int(self.bounds.shape[0])

    def within(self, value: float, rel: float = 0.01) -> bool:
        """True when ``value`` is within ``rel`` (relative to |f*|) of the HF optimum."""
        return value <= self.f_opt + rel * abs(self.f_opt)

    def target(self, rel: float = 0.01) -> float:
        """f* + rel · (f_max − f*): ``rel`` of the HF range above the global optimum."""
        if not np.isfinite(self.f_max):
            raise ValueError(f"benchmark {self.name!r} has no f_max")
        return self.f_opt + rel * (self.f_max - self.f_opt)


def _x(x: np.ndarray, d: int) -> np.ndarray:
    x = np.atleast_2d(np.asarray(x, float))
    if x.shape[1] != d:
        raise ValueError(f"expected points of dimension {d}, got shape {x.shape}")
    return x


def forrester_hf(x: np.ndarray) -> np.ndarray:
    x = _x(x, 1)[:, 0]
    return (6 * x - 2) ** 2 * np.sin(12 * x - 4)


def forrester_lf(x: np.ndarray) -> np.ndarray:
    """Forrester et al. (2008) LF: 0.5 f_H + 10(x − 0.5) + 5."""
    xv = _x(x, 1)[:, 0]
    return 0.5 * forrester_hf(x) + 10 * (xv - 0.5) + 5


def forrester_lf_minus5(x: np.ndarray) -> np.ndarray:
    """AVT-331 sign of the Forrester LF: 0.5 f_H + 10(x − 0.5) − 5."""
    xv = _x(x, 1)[:, 0]
    return 0.5 * forrester_hf(x) + 10 * (xv - 0.5) - 5


def _avt_f1(x: np.ndarray) -> np.ndarray:
    xv = _x(x, 1)[:, 0]
    return 0.5 * forrester_hf(x) + 10 * (xv - 0.5) - 5


def _avt_f2(x: np.ndarray) -> np.ndarray:
    xv = _x(x, 1)[:, 0]
    return 0.75 * forrester_hf(x) + 5 * (xv - 0.5) - 2


def _avt_f3(x: np.ndarray) -> np.ndarray:
    xv = _x(x, 1)[:, 0]
    return (5.5 * xv - 2.5) ** 2 * np.sin(12 * xv - 4)


def currin_hf(x: np.ndarray) -> np.ndarray:
    x = _x(x, 2)
    x1, x2 = x[:, 0], x[:, 1]
    with np.errstate(divide="ignore", over="ignore"):
        fact = np.where(x2 > 0, 1 - np.exp(-1 / (2 * np.where(x2 > 0, x2, 1.0))), 1.0)
    return fact * (2300 * x1**3 + 1900 * x1**2 + 2092 * x1 + 60) / (
        100 * x1**3 + 500 * x1**2 + 4 * x1 + 20)


def currin_lf(x: np.ndarray) -> np.ndarray:
    x = _x(x, 2)
    x1, x2 = x[:, 0], x[:, 1]
    x2m = np.maximum(x2 - 0.05, 0.0)
    pts = [(x1 + 0.05, x2 + 0.05), (x1 + 0.05, x2m), (x1 - 0.05, x2 + 0.05), (x1 - 0.05, x2m)]
    return 0.25 * sum(currin_hf(np.column_stack(p)) for p in pts)


def park91a_hf(x: np.ndarray) -> np.ndarray:
    x = _x(x, 4)
    x1 = np.maximum(x[:, 0], 1e-8)
    x2, x3, x4 = x[:, 1], x[:, 2], x[:, 3]
    return (x1 / 2 * (np.sqrt(1 + (x2 + x3**2) * x4 / x1**2) - 1)
            + (x1 + 3 * x4) * np.exp(1 + np.sin(x3)))


def park91a_lf(x: np.ndarray) -> np.ndarray:
    """Xiong, Qian & Wu (2013) LF of Park91a."""
    x = _x(x, 4)
    x1 = np.maximum(x[:, 0], 1e-8)
    return (1 + np.sin(x1) / 10) * park91a_hf(x) - 2 * x1 + x[:, 1] ** 2 + x[:, 2] ** 2 + 0.5


def park91b_hf(x: np.ndarray) -> np.ndarray:
    x = _x(x, 4)
    return (2 / 3) * np.exp(x[:, 0] + x[:, 1]) - x[:, 3] * np.sin(x[:, 2]) + x[:, 2]


def park91b_lf(x: np.ndarray) -> np.ndarray:
    return 1.2 * park91b_hf(x) - 1


BOREHOLE_BOUNDS = np.array([[0.05, 0.15], [100, 50000], [63070, 115600], [990, 1110],
                            [63.1, 116], [700, 820], [1120, 1680], [9855, 12045]], float)


def _borehole(x: np.ndarray, num: float, lin: float) -> np.ndarray:
    x = _x(x, 8)
    rw, r, tu, hu, tl, hl, ll, kw = x.T
    lg = np.log(r / rw)
    return num * tu * (hu - hl) / (lg * (lin + 2 * ll * tu / (lg * rw**2 * kw) + tu / tl))


def borehole_hf(x: np.ndarray) -> np.ndarray:
    return _borehole(x, 2 * np.pi, 1.0)


def borehole_lf(x: np.ndarray) -> np.ndarray:
    return _borehole(x, 5.0, 1.5)


BENCHMARKS: dict[str, Benchmark] = {
    "forrester": Benchmark("forrester", (forrester_lf, forrester_hf), np.array([[0.0, 1.0]]),
                           (0.1, 1.0), -6.020740, np.array([0.757249]),
                           "Forrester et al. 2008 LF (+5)", 15.829732),
    "forrester_m5": Benchmark("forrester_m5", (forrester_lf_minus5, forrester_hf),
                              np.array([[0.0, 1.0]]), (0.1, 1.0), -6.020740,
                              np.array([0.757249]), "AVT-331 LF sign (-5)", 15.829732),
    "forrester_avt4": Benchmark("forrester_avt4", (_avt_f1, _avt_f2, _avt_f3, forrester_hf),
                                np.array([[0.0, 1.0]]), (0.01, 0.1, 0.3, 1.0), -6.020740,
                                np.array([0.757249]), "AVT-331 4 levels (f1 with -5)",
                                15.829732),
    "currin": Benchmark("currin", (currin_lf, currin_hf), np.array([[0.0, 1.0], [0.0, 1.0]]),
                        (0.1, 1.0), 1.180408, np.array([0.0, 1.0]), "minimised", 13.798722),
    "park91a": Benchmark("park91a", (park91a_lf, park91a_hf), np.tile([[0.0, 1.0]], (4, 1)),
                         (0.1, 1.0), 0.0, np.array([0.0, 0.5, 0.0, 0.0]),
                         "infimum at x1 -> 0, x4 = 0", 25.589254),
    "park91b": Benchmark("park91b", (park91b_lf, park91b_hf), np.tile([[0.0, 1.0]], (4, 1)),
                         (0.1, 1.0), 2 / 3, np.array([0.0, 0.0, 0.0, 0.5]), "", 5.926037),
    "borehole": Benchmark("borehole", (borehole_lf, borehole_hf), BOREHOLE_BOUNDS, (0.1, 1.0),
                          7.819676, np.array([0.05, 5e4, 63070, 990, 63.1, 820, 1680, 9855]),
                          "", 309.575588),
}


def get_benchmark(name: str) -> Benchmark:
    """Return a benchmark by name (see :data:`BENCHMARKS`)."""
    try:
        return BENCHMARKS[name]
    except KeyError:
        raise ValueError(f"unknown benchmark {name!r}; choose one of "
                         f"{sorted(BENCHMARKS)}") from None
