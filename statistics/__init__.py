"""Style statistics of a dataset and the transfer methods built from them alone.

``fit`` (per-style moments and spectra, the statistics file), ``spectra`` (power spectra and
zero-phase shaping), ``closure`` (closed lips kept closed), ``methods`` (offset, moments,
spectral). This layer sits above ``datasets`` and below ``train``: a generator may start from
these methods, and the evaluation measures them as baselines.
"""
