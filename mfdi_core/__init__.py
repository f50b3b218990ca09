"""mfdi_core: the algorithms of mfdi, pure Python (never imports ROS).

Rooms: EMA models (``mfdi_core.ema``), two-stage DMD-SOM compression
(``mfdi_core.compression``), multifidelity Bayesian optimisation (``mfdi_core.bayes``),
inference — the Diagnoser facade, discrepancy, identifiability, campaigns (``mfdi_core.fdi``) —
and recorded data — bags, CSV import, manoeuvre streaming (``mfdi_core.bags``). The root keeps
what every room uses: the ``mfdi`` command line (``cli``), the executor (``parallel``),
``progress``, ``sampling`` and the ROS interface table as plain data (``interfaces``).
"""
__version__ = "0.1.0"
