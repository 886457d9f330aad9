"""Latent Activation Editing: the policy, the classifier and the editor, their artifacts."""

from envs import numerics as _numerics

_numerics.pin()  # XLA reads its flags when the backend starts: before anything compiles
