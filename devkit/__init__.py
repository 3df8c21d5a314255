"""Helpers shared by the scripts in ``bench/`` (user benchmarks) and ``experiments/``
(development measurements) and by the tests, imported as ``facts.devkit`` (no ``sys.path``
changes, no imports from ``tests/``). The top layer of :data:`facts.LAYERS`: nothing in the
toolkit imports it.

- :mod:`facts.devkit.tiny_models`: tiny random-weight checkpoints (export, transfer, live);
- :mod:`facts.devkit.stores`: a random dataset store of any size (timing);
- :mod:`facts.devkit.paired`: measurements on a synthetic paired corpus (transfers with their
  true partner takes, the ideal transfer, paired errors per control group, V's style invariance).
"""
