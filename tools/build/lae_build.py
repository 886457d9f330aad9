"""The build backend: setuptools' own (`setuptools.build_meta`), with one notice left out.

An editable install of a flat layout (envs/, lae_jax/, loops/, ... side by side) makes
setuptools emit an informational "Editable installation ... be careful with folders in your
working directory" notice, which pip (26 on) prints as a warning on every `pip install -e .`.
It says nothing about this project; everything else setuptools warns about still shows.
"""

import warnings

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403 - the whole PEP 517/660 interface


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"\s*Editable installation")
        return _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
