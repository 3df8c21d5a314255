"""Windowed, normalised, versioned datasets built from manifests of takes."""
