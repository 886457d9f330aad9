"""Trained parameters and golden vectors as C headers."""

from envs import numerics as _numerics

_numerics.pin()  # XLA reads its flags when the backend starts: before anything compiles
