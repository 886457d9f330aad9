"""The `lae` command: the one entry point of lae-jax, and the only module that wires the packages
together (envs <- lae_jax <- train, export <- lae_cli; nothing imports this package).

    lae --help
    lae COMMAND --help

Every bad input -- an unknown `--set` field, a bad value, a missing or mismatched artifact, a
seed outside its range, an unreadable file -- ends here: one line naming the field or file and
the fix, exit code 2, no traceback. A failure of the run itself keeps its traceback (exit 1).
"""

from __future__ import annotations

import argparse
import sys

from lae_cli import lae_commands, policy_commands, tools


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lae",
        description="Latent Activation Editing for multi-quadrotor policies (JAX): train a base "
        "policy, fit the editor on its latents, and evaluate the edited policy against it.",
        epilog="`lae COMMAND --help` describes each command.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    lae_commands.add_demo(sub)
    tools.add_simulate(sub)
    policy_commands.add(sub)
    lae_commands.add(sub)
    tools.add_export(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from envs.config import ConfigError
    from lae_jax.artifacts import ArtifactError

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ArtifactError, ConfigError, FileNotFoundError, NotADirectoryError,
            PermissionError) as e:  # bad input: one clear line
        print(f"lae {args.command}: {e}", file=sys.stderr)
        return 2
