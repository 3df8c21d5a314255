"""FACTS: facial animation style transfer that keeps lip-sync.

Subpackages: ``facts.toolkit`` (clips, file formats, audio, resampling), ``facts.phonemes``
(phoneme recognition, viseme map, alignment), ``facts.datasets`` (windowed datasets),
``facts.train`` (networks, losses, trainer, checkpoints) and ``facts.commands`` (the CLI's
subcommands, run through ``facts.cli``).
"""

__version__ = "0.1.0"
