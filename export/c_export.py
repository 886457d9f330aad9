"""`lae export`'s job: a policy + editor bundle (from artifacts, or seeded stand-ins) written
as the C runtime's headers with golden vectors from JAX."""

from __future__ import annotations

from pathlib import Path

import jax

from export.bundle import (
    load_bundle,
    random_bundle,
    random_observations,
    random_walk_observations,
)
from export.golden import golden_vectors
from export.headers import param_counts, write_headers
from lae_jax.editor import EditorConfig


def _editor_config(base: EditorConfig | None, overrides: dict) -> EditorConfig | None:
    if base is None and not overrides:
        return None
    return EditorConfig(**{**(base or EditorConfig()).to_dict(), **overrides})


def export_c(out, *, policy=None, classifier=None, lcwm=None, random_seed: int | None = None,
             editor_overrides: dict | None = None, fmt: str = "hex", golden_n: int = 8,
             golden_t: int = 64, golden_seed: int = 0) -> dict:
    """Write the headers into `out`; returns the summary `lae export` prints."""
    over = dict(editor_overrides or {})
    k1, k2 = jax.random.split(jax.random.PRNGKey(golden_seed))
    obs, obs_seq = random_observations(k1, golden_n), random_walk_observations(k2, golden_t)
    if random_seed is not None:
        # calibrated on the golden walk: about half its steps flagged, so edits happen
        bundle = random_bundle(random_seed, _editor_config(EditorConfig(), over),
                               calibration_obs=obs_seq)
    else:
        bundle = load_bundle(policy, classifier, lcwm, None)
        cfg = _editor_config(bundle.editor, over)
        if cfg is not None and cfg != bundle.editor:
            bundle = load_bundle(policy, classifier, lcwm, cfg)
    vectors = golden_vectors(bundle, obs, obs_seq, golden_seed)
    paths = write_headers(bundle, Path(out), vectors, fmt)
    counts = param_counts(bundle)
    flags = vectors["seq_flags"]
    return {
        "fingerprint": bundle.fingerprint(), "sources": bundle.sources,
        "editor": bundle.editor.to_dict(), "params": counts,
        "lae_params": counts["classifier"] + counts["gru"],
        "golden_sequence": {"steps": int(len(flags)), "flagged": int((flags & 1).sum()),
                            "edited": int((flags >> 1 & 1).sum())},
        "files": {k: str(v) for k, v in paths.items()}}
