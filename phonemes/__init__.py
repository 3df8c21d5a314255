"""Phonemes and visemes: the recogniser, the 392 -> 16 viseme map, phone sources, alignment."""
