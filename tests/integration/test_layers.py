"""The layers point one way: envs <- lae_jax <- train, export <- lae_cli, and nothing imports
the CLI. No module uses another module's underscore names."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# What each package may import of ours (besides itself).
ALLOWED = {
    "envs": set(),
    "lae_jax": {"envs"},
    "train": {"envs", "lae_jax"},
    "export": {"envs", "lae_jax"},
    "lae_cli": {"envs", "lae_jax", "train", "export"},
}


def _modules():
    for package in ALLOWED:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield package, path, ast.parse(path.read_text(), str(path))


def _imports(tree):
    """(line, imported module, names imported from it) of every import, nested ones too."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name, []
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.lineno, node.module, [a.name for a in node.names]


def test_packages_import_only_the_layers_below():
    bad = []
    for package, path, tree in _modules():
        for line, module, _ in _imports(tree):
            top = module.split(".")[0]
            if top in ALLOWED and top != package and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


def test_no_module_uses_another_modules_private_names():
    bad = []
    for _package, path, tree in _modules():
        aliases = {}  # local name -> our module it names
        for line, module, names in _imports(tree):
            if module.split(".")[0] not in ALLOWED:
                continue
            for name in names:
                if name.startswith("_") and name != "__version__":
                    bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}.{name}")
                aliases[name] = f"{module}.{name}"
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.split(".")[0] in ALLOWED:
                        aliases[a.asname or a.name.split(".")[0]] = a.name
            elif isinstance(node, ast.ImportFrom) and node.module:
                for a in node.names:
                    if a.asname and node.module.split(".")[0] in ALLOWED:
                        aliases[a.asname] = f"{node.module}.{a.name}"
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__") and isinstance(node.value, ast.Name)
                    and node.value.id in aliases):
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno} uses "
                           f"{aliases[node.value.id]}.{node.attr}")
    assert not bad, "\n".join(bad)


def test_the_check_sees_a_violation():
    tree = ast.parse("def f():\n    from train import evaluate as ev\n    return ev.base_act\n")
    assert [m for _, m, _ in _imports(tree)] == ["train"]
