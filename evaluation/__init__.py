"""Evaluation of trained models: style accuracy, lip-sync, content metrics, the ablation, reports."""
