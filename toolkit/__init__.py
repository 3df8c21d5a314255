"""Clips, file formats, rig profiles, audio I/O and resampling: the toolkit every stage uses."""
