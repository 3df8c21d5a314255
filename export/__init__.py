"""Trained models into files engines run: ONNX export with model cards, and style transfer of takes."""
