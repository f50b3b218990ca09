"""mfdi_core: the algorithms of mfdi, pure Python (never imports ROS).

EMA models (``mfdi_core.ema``), two-stage DMD-SOM compression (``mfdi_core.compression``),
multifidelity Bayesian inversion (``mfdi_core.bayes``), the Diagnoser facade (``mfdi_core.fdi``),
campaigns and the ``mfdi`` command line.
"""
__version__ = "0.1.0"
