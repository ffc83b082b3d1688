"""Fold planning: fold sequences placed on a fitted model, and g-fold trajectories (thesis §3.8)."""
