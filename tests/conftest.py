"""Shared by every test folder: this file puts tests/ on the import path (pytest's rootdir
rule), so the helpers in tests/tiny_runs.py are one import away from any test."""
