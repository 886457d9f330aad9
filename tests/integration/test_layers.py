"""The layers point one way, with no circle anywhere:

    envs <- lae_jax <- loops, export <- experiments <- lae_cli        (bench: on the library)

The library (envs, lae_jax, loops, export) never imports the experiments, nothing imports the
command line or the benchmarks, no module imports another in a circle (function-level imports
included: they are imports too), and no module uses another module's underscore names."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
LIBRARY = {"envs", "lae_jax", "loops", "export"}
# What each package may import of ours (besides itself).
ALLOWED = {
    "envs": set(),
    "lae_jax": {"envs"},
    "loops": {"envs", "lae_jax"},
    "export": {"envs", "lae_jax"},
    "experiments": {"envs", "lae_jax", "loops"},
    "lae_cli": {"envs", "lae_jax", "loops", "export", "experiments"},
    "bench": {"envs", "lae_jax", "loops", "export", "experiments"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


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


def _targets(module: str, names: list[str], known: set[str], importer: str = "") -> list[str]:
    """Our modules an import statement in `importer` loads: `from loops import evaluate`
    loads loops.evaluate, and the package loops unless the importer is part of it (a package's
    own modules run inside its __init__, so that is no circle; `from loops import X` of a name
    defined in loops/__init__.py is one)."""
    out = []
    parts = module.split(".")
    for i in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
        prefix = ".".join(parts[:i])
        inside = importer == prefix or importer.startswith(prefix + ".")
        if prefix in known and (i == len(parts) or not inside):
            out.append(prefix)
    submodules = [f"{module}.{n}" for n in names if f"{module}.{n}" in known]
    if submodules and len(submodules) == len(names):  # `from pkg import mod`: not pkg's names
        out = [t for t in out if t != module or not (importer + ".").startswith(module + ".")]
    return out + submodules


def _graph() -> dict[str, set[str]]:
    mods = list(_modules())
    known = {_module_name(p) for _, p, _ in mods}
    graph: dict[str, set[str]] = {}
    for _, path, tree in mods:
        me = _module_name(path)
        edges = graph.setdefault(me, set())
        for _, module, names in _imports(tree):
            edges.update(t for t in _targets(module, names, known, me) if t != me)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_packages_import_only_the_layers_below():
    bad = []
    for package, path, tree in _modules():
        for line, module, _ in _imports(tree):
            top = module.split(".")[0]
            if top in ALLOWED and top != package and top not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {module}")
    assert not bad, "\n".join(bad)


def test_the_library_never_imports_the_experiments_nor_the_command():
    for package in LIBRARY:
        assert not ALLOWED[package] & {"experiments", "lae_cli", "bench"}, package
    assert all("lae_cli" not in v and "bench" not in v for v in ALLOWED.values())


def test_no_import_circle_in_any_package():
    cycles = _cycles(_graph())
    assert not cycles, "import circles:\n" + "\n".join(" -> ".join(c) for c in cycles)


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


def test_the_checks_see_a_violation_and_a_circle():
    tree = ast.parse("def f():\n    from loops import evaluate as ev\n    return ev.base_act\n")
    assert [m for _, m, _ in _imports(tree)] == ["loops"]
    assert _targets("loops", ["evaluate"], {"loops", "loops.evaluate"}) == ["loops",
                                                                           "loops.evaluate"]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_importing_any_module_computes_nothing_on_jax():
    """`envs.numerics.pin()` must run before JAX's backend starts (XLA reads its flags then), so
    a script may import anything of ours first and pin after: no module may compute with JAX at
    import (a module constant such as `float(jnp.log(...))` would start the backend with the
    machine's own numerics)."""
    import subprocess
    import sys

    names = sorted({_module_name(path) for package, path, _ in _modules()
                    if package != "bench" and not path.name.startswith("__main__")})
    code = ("import importlib, sys\nimport jax._src.xla_bridge as xb\n"
            f"for name in {names!r}:\n    importlib.import_module(name)\n"
            "    if xb._backends:\n        sys.exit('started by ' + name)\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
