"""What is built on the library to answer questions: the pipeline driver, sweeps, Table I,
the probes of the editing step and the action's sensitivity, the figures, and the paper's
numbers (`paper.json`). Nothing in the library (envs, lae_jax, loops, export) imports it."""
