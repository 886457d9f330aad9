"""Jitted loops: PPO, latent collection, fitting, selection and evaluation."""
