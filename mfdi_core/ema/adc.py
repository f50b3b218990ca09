"""Current ADC of the drive: quantisation of the measured phase currents and of I.

A mid-tread converter of ``bits`` over ±``full_scale`` [A] has the step (LSB)

    q = 2 · full_scale / 2^bits         (12 bit over ±25 A: q = 12.2 mA)

and reads x as q · round(x / q), clipped to its codes [−full_scale, full_scale − q]; inside
the range the error is at most q/2. The quantisation belongs to the measurement, so
:func:`mfdi_core.ema.simulate` applies it to the measured signals, i.e. after the sensor noise
(``noise_std > 0``): a noise-free run stays the expected signal, which is what the measured
mean is when the noise dithers the converter (σ ≳ q/2; the rounding then adds q²/12 to the
noise variance and nothing to the mean).
"""
from __future__ import annotations

import numpy as np

from mfdi_core.ema.params import EMAParameters


def adc_lsb(params: EMAParameters) -> float:
    """Quantisation step q = 2 full_scale / 2^bits [A]; 0 when ``adc_bits`` = 0 (no ADC)."""
    if params.adc_bits == 0:
        return 0.0
    return 2.0 * params.adc_full_scale / float(2 ** params.adc_bits)


def quantise(x: np.ndarray, params: EMAParameters) -> np.ndarray:
    """The ADC reading of currents ``x`` [A] (a new array; ``x`` itself when there is no ADC)."""
    q = adc_lsb(params)
    if q == 0.0:
        return x
    codes = np.round(np.asarray(x, dtype=np.float64) / q)
    top = round(params.adc_full_scale / q)
    return q * np.clip(codes, -top, top - 1)
