"""`python -m lae_cli ARGS` is `lae ARGS` (the Makefile of c_runtime/ calls it so)."""

from lae_cli import entry

entry()
