"""Shipped data of the built-in hand (builtin_right.npz, made by hoi_core.hand.builtin)."""
