"""Docs that run: every command the README, docs/ and c_runtime/ name is a command of this
version. Each `lae ...` command line found in them parses with the real parser (a dry run: the
command exists, every flag is a field, every value has the field's type, and the configs' own
checks pass); each `python bench/...` or `python tests/...` script accepts `--help`; the
`make -C c_runtime ...` targets exist. A command of an earlier version is written with the
commit it ran at (`git checkout COMMIT && lae ...`), and that commit must exist. The commands
themselves run at a tiny size in the suites of their packages (tests/*/)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from lae_cli import COMMANDS
from lae_cli.cli import parse

ROOT = Path(__file__).resolve().parents[2]
DOCS = sorted([ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "c_runtime").rglob(
    "*.md")])
# Placeholders the docs use for paths and values.
PLACEHOLDER = {"DIR": "d", "OUT": "o", "RUN": "r", "RUN_DIR": "r", "FILE": "f.json",
               "VAL.json": "v.json", "EDITOR": "e", "EDITOR_DIR": "e", "POLICY_DIR": "p",
               "F": "f.json", "N": "3", "K": "3", "S": "900000000", "M": "2", "G": "1.5",
               "H": "250", "P": "threshold", "NAME": "sae", "PARAM": "threshold",
               "VALUES": "1,2", "T": "10", "D": "0.2"}


def _snippets(text: str):
    """(line number, command) of every inline code span and code-block line."""
    for m in re.finditer(r"```([a-z]*)\n(.*?)```", text, re.S):
        if m.group(1) not in ("", "bash", "sh", "console"):  # text, python: not commands
            continue
        start = text[:m.start()].count("\n") + 2
        body = m.group(2).replace("\\\n", " ")
        for i, line in enumerate(body.splitlines()):
            yield start + i, line.split(" #")[0].strip()  # a shell comment ends the command
    prose = re.sub(r"```.*?```", "", text, flags=re.S)
    for m in re.finditer(r"(?<!`)`([^`]+?)`(?!`)", prose):  # a span may wrap onto a next line
        if "\n\n" not in m.group(1):
            yield prose[:m.start()].count("\n") + 1, " ".join(m.group(1).split())


def _commands(kind: str):
    """Every documented command of `kind` ('lae', 'script', 'make', 'historical'), with where
    it is written."""
    out = []
    for doc in DOCS:
        text = doc.read_text()
        for line, snip in _snippets(text):
            for part in re.split(r"\s*(?:&&|;|\|)\s*", snip):
                part = part.strip()
                hist = re.match(r"git checkout ([0-9a-f]{7,40})", snip)
                where = f"{doc.relative_to(ROOT)}:{line or '?'}"
                if hist:
                    if kind == "historical":
                        out.append((where, hist.group(1)))
                    break
                words = part.split()
                if not words:
                    continue
                if words[0].endswith("lae") and len(words) > 1 and kind == "lae":
                    out.append((where, part))
                elif kind == "script" and re.match(r"(\S*python3?) (bench|tests)/\S+\.py", part):
                    out.append((where, part))
                elif kind == "make" and words[0] == "make" and "-C" in words:
                    out.append((where, part))
    return out


def _argv(command: str) -> list[str]:
    text = command.replace("[options]", " ").replace("V1,V2,...", "0.5,0.7")
    text = text.replace("[", " ").replace("]", " ")
    words = shlex.split(text.replace("...", " ").replace("\\", " "))
    # an upper-case word is a placeholder: a known one's stand-in, else a path-like string
    return [PLACEHOLDER.get(w, "x" if re.fullmatch(r"[A-Z][A-Z0-9_]*", w) else w)
            for w in words[1:]]


LAE = _commands("lae")


def test_the_docs_name_lae_commands():
    assert len(LAE) > 30, LAE
    names = {c.name for c in COMMANDS}
    named = {_argv(c)[0] for _, c in LAE}
    assert named >= names, f"commands no doc names: {sorted(names - named)}"


@pytest.mark.parametrize("where,command", LAE, ids=[w for w, _ in LAE])
def test_every_documented_lae_command_parses(where, command):
    argv = _argv(command)
    if command.split()[1] == "COMMAND":  # `lae COMMAND --help`: any command
        return
    assert argv[0] in {c.name for c in COMMANDS}, f"{where}: no command `lae {argv[0]}`"
    if len(argv) == 1 or argv[-1:] == ["--help"]:  # a mention of the command in prose
        return
    try:
        cmd, options, config = parse(COMMANDS, argv)
        if cmd.name == "sweep":  # its values are checked against the setting they sweep
            from experiments import sweep_params

            spec = sweep_params.param_spec(options.param)
            for v in sweep_params.parse_values(options.param, options.values):
                if spec.kind == "fit":
                    sweep_params.settings_of(spec, config, v)
    except SystemExit as e:  # --help
        assert e.code == 0, (where, command)
    except Exception as e:  # noqa: BLE001 - reported with where it is written
        pytest.fail(f"{where}: `{command}` does not parse: {e}")


def test_every_documented_script_takes_help():
    seen = set()
    for where, command in _commands("script"):
        script = re.search(r"((?:bench|tests)/\S+\.py)", command).group(1)
        if script in seen:
            continue
        seen.add(script)
        assert (ROOT / script).is_file(), f"{where}: {script} does not exist"
        r = subprocess.run([sys.executable, script, "--help"], cwd=ROOT, capture_output=True,
                           text=True, timeout=120)
        assert r.returncode == 0, f"{where}: {script} --help: {r.stderr[-500:]}"
    assert seen


def test_every_documented_make_target_exists():
    for where, command in _commands("make"):
        words = command.split()
        directory = words[words.index("-C") + 1]
        targets = [w for w in words[words.index("-C") + 2:] if "=" not in w]
        makefile = (ROOT / directory / "Makefile").read_text()
        if not targets and re.search(r"^include ", makefile, re.M):
            continue  # the default target comes from the makefile it includes
        for t in targets or ["all"]:
            assert re.search(rf"^{re.escape(t)}\s*:", makefile, re.M), f"{where}: no target {t}"


def test_commands_of_earlier_versions_name_a_commit_of_this_repository():
    for where, commit in _commands("historical"):
        r = subprocess.run(["git", "cat-file", "-e", f"{commit}^{{commit}}"], cwd=ROOT,
                           capture_output=True)
        assert r.returncode == 0, f"{where}: commit {commit} is not in this repository"


def test_the_readme_command_table_and_the_cli_reference_are_generated():
    from lae_cli.docs import cli_reference, readme_with_table

    readme = (ROOT / "README.md").read_text()
    assert readme_with_table(readme) == readme, "README.md: run `python -m lae_cli.docs`"
    assert (ROOT / "docs" / "cli.md").read_text() == cli_reference(), \
        "docs/cli.md: run `python -m lae_cli.docs`"


def test_the_readme_stands_alone():
    readme = (ROOT / "README.md").read_text()
    assert "../shared" not in readme and "arXiv:2509.20623" in readme
    for link in re.findall(r"\]\(([^)]+)\)", readme):
        assert (ROOT / link).exists(), f"README.md links {link}, which is not in the repository"
    assert len(readme.splitlines()) <= 210


@pytest.mark.slow  # a long proof: `python -m pytest -m slow`, CI's second step
def test_make_c_runtime_test_works_from_a_fresh_checkout(tmp_path):
    """`make -C c_runtime test`, as c_runtime/README.md and docs/c-runtime.md say, with no
    headers exported yet: its header rule runs `lae export` itself."""
    import shutil

    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("make or cc missing")
    build = tmp_path / "build"
    r = subprocess.run(["make", "-C", "c_runtime", "test", f"BUILD={build}",
                        f"PYTHON={sys.executable}"], cwd=ROOT, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert (build / "generated" / "lae_params.h").is_file()
