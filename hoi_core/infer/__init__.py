"""Inference: multi-view SVHO reconstruction (reconstruct.py)."""
