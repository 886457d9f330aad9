"""Figures written as every output is: through a temporary file renamed into place."""

from __future__ import annotations

import os
from pathlib import Path

from lae_jax.errors import WriteError


def save_figure(fig, path, **savefig_kw) -> Path:
    """`fig.savefig(path)` through a temporary file renamed into place, then the figure closed:
    a full disk or a read-only place is one `WriteError` naming `path`, with nothing left."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **savefig_kw)
        os.replace(tmp, path)
    except (OSError, ValueError) as e:  # PIL reports a short write as either
        tmp.unlink(missing_ok=True)
        if isinstance(e, ValueError) and "format" in str(e):
            raise
        raise WriteError(path, e) from e
    finally:
        fig.clf()
        try:
            import matplotlib.pyplot as plt

            plt.close(fig)
        except Exception:  # noqa: BLE001 - a figure made without pyplot
            pass
    return path
