"""Trained parameters and golden vectors as C headers."""
