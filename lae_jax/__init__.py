"""Latent Activation Editing: the policy, the classifier and the editor, their artifacts."""
