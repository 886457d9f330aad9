"""`lae export`: artifact directories (or seeded stand-ins) -> C headers for c_runtime/.

    lae export --policy runs/policy --classifier runs/clf --lcwm runs/lcwm --out c_runtime/gen
    lae export --random-seed 0 --site z1_partial --out c_runtime/build/generated
    python -m export.cli ...            # the same without the `lae` entry point

Writes lae_config.h, lae_params.h and lae_golden.h, and prints one JSON line with the
fingerprint, the parameter counts and the paths. Wire into the `lae` command with
`add_export_command(subparsers)`; the handler is `run_export(args)`.
"""

from __future__ import annotations

import argparse
import json
import sys

import jax

from export.bundle import (
    load_bundle,
    random_bundle,
    random_observations,
    random_walk_observations,
)
from export.c_format import FORMATS
from export.golden import golden_vectors
from export.headers import param_counts, write_headers
from lae_jax.editor import SITES, EditorConfig


def add_export_command(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export", help="write the C runtime's headers from artifacts",
                              description=__doc__.split("\n\n")[0])
    src = p.add_argument_group("sources (artifact directories, or --random-seed)")
    src.add_argument("--policy", help="policy run directory")
    src.add_argument("--classifier", help="classifier run directory (or an editor directory "
                     "holding {'classifier', 'lcwm'} when --lcwm is left out)")
    src.add_argument("--lcwm", help="GRU LCWM run directory")
    src.add_argument("--random-seed", type=int, default=None,
                     help="export seeded random stand-ins instead (until trained ones exist)")
    ed = p.add_argument_group("editing settings (default: from the manifests, else defaults)")
    ed.add_argument("--site", choices=SITES)
    ed.add_argument("--history-n", type=int)
    ed.add_argument("--threshold", type=float)
    p.add_argument("--out", required=True, help="directory for the headers")
    p.add_argument("--format", choices=FORMATS, default="hex",
                   help="float literals: hexfloat (default) or %%.9g")
    p.add_argument("--golden-n", type=int, default=8, help="single-shot golden vectors")
    p.add_argument("--golden-t", type=int, default=64, help="golden Algorithm-1 sequence steps")
    p.add_argument("--golden-seed", type=int, default=0)
    p.set_defaults(handler=run_export)
    return p


def _editor_config(args, base: EditorConfig | None) -> EditorConfig | None:
    over = {k: v for k, v in (("site", args.site), ("history_n", args.history_n),
                              ("threshold", args.threshold)) if v is not None}
    if base is None and not over:
        return None
    return EditorConfig(**{**(base or EditorConfig()).to_dict(), **over})


def run_export(args) -> int:
    k1, k2 = jax.random.split(jax.random.PRNGKey(args.golden_seed))
    obs, obs_seq = random_observations(k1, args.golden_n), \
        random_walk_observations(k2, args.golden_t)
    if args.random_seed is not None:
        if args.policy or args.classifier or args.lcwm:
            raise SystemExit("lae export: give artifact directories or --random-seed, not both")
        # calibrated on the golden walk: about half its steps flagged, so edits happen
        bundle = random_bundle(args.random_seed, _editor_config(args, EditorConfig()),
                               calibration_obs=obs_seq)
    else:
        if not (args.policy and args.classifier):
            raise SystemExit("lae export: --policy and --classifier are required "
                             "(or --random-seed for stand-ins)")
        bundle = load_bundle(args.policy, args.classifier, args.lcwm, None)
        cfg = _editor_config(args, bundle.editor)
        if cfg is not None and cfg != bundle.editor:
            bundle = load_bundle(args.policy, args.classifier, args.lcwm, cfg)
    vectors = golden_vectors(bundle, obs, obs_seq, args.golden_seed)
    paths = write_headers(bundle, args.out, vectors, args.format)
    counts = param_counts(bundle)
    flags = vectors["seq_flags"]
    print(json.dumps({
        "fingerprint": bundle.fingerprint(), "sources": bundle.sources,
        "editor": bundle.editor.to_dict(), "params": counts,
        "lae_params": counts["classifier"] + counts["gru"],
        "golden_sequence": {"steps": int(len(flags)), "flagged": int((flags & 1).sum()),
                            "edited": int((flags >> 1 & 1).sum())},
        "files": {k: str(v) for k, v in paths.items()}}))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m export.cli")
    sub = parser.add_subparsers(dest="command", required=True)
    add_export_command(sub)
    args = parser.parse_args(["export", *(sys.argv[1:] if argv is None else argv)])
    return args.handler(args)


if __name__ == "__main__":
    raise SystemExit(main())
