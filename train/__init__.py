"""Jitted loops: PPO, latent collection, fitting, selection and evaluation."""

from envs import numerics as _numerics

_numerics.pin()  # XLA reads its flags when the backend starts: before anything compiles
