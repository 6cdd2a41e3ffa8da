"""Trainers, one file per model: ae.py (P-VQ-VAE), svho.py (SVHO classifier)."""
