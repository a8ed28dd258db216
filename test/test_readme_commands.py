"""Every command the README shows runs as written in the README's environment.

The README's environment is the repo root after ``make build`` (``make demo`` / ``make test`` build)
and ``source activate.bash``. Commands are the lines of its indented blocks and of ```bash / ```sh
fences, plus inline code spans that start like a command (``python -m ...``, ``make ...``). Fences
without a language are output (the demo's timeline) and ```python / ```yaml fences are code.

For each command, without running anything long: the executable resolves (a ``make`` target of the
Makefile, a console script of setup.py found on PATH in ``install/wm_monitor/lib/wm_monitor``, a
``python -m`` module, a ``python <script>`` file), the files it names exist (outputs: after
``--out`` / ``--md`` / ``--figures`` or under ``runs/``, are not checked), and ``--help`` exits 0.
The section on a stock ROS installation runs elsewhere (``~/ws``, /opt/ros, the ``ros2`` CLI): there
only the package's own names are checked (``ros2 run``/``launch`` targets, the requirements file).
``python -m`` modules and ``benchmarks/`` scripts named in docs/*.md are checked too.
"""
from __future__ import annotations

import ast
import re
import shlex
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Set

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
PACKAGE = "wm_monitor"
LIB = Path("install") / PACKAGE / "lib" / PACKAGE
STOCK_ROS_HEADING = "On a stock ROS 2"
OUTPUT_OPTIONS = {"--out", "--md", "--figures"}
OUTPUT_DIRS = ("runs/",)
HELP_TIMEOUT_S = 120
COMMAND_LANGUAGES = {"bash", "sh", "shell", "console"}
INLINE_COMMAND = re.compile(r"^((python|\.venv/bin/python|make|source)\s|[a-z_]+ --\w)")  # `evaluate_detectors --long`


@dataclass(frozen=True)
class Command:
    line: int
    text: str
    stock_ros: bool

    def __str__(self) -> str:
        return f"README.md:{self.line}: {self.text}"


def readme_commands(text: str) -> List[Command]:
    """Command lines of the README (see the module docstring for what counts)."""
    commands: List[Command] = []
    lines = text.splitlines()
    fence: Optional[str] = None
    stock = False
    previous_blank = True
    in_indented = False
    for number, line in enumerate(lines, start=1):
        if line.startswith("#") and fence is None:
            stock = line.lstrip("# ").startswith(STOCK_ROS_HEADING)
        if line.startswith("```"):
            fence = None if fence is not None else (line[3:].strip() or "output")
            previous_blank, in_indented = False, False
            continue
        if fence is not None:
            if fence in COMMAND_LANGUAGES and line.strip():
                commands.append(Command(number, line.strip(), stock))
            continue
        if line.startswith("    ") and line.strip() and (previous_blank or in_indented):
            in_indented = True
            commands.append(Command(number, line.strip(), stock))
        else:
            in_indented = False
            for span in re.findall(r"`([^`]+)`", line):
                if INLINE_COMMAND.match(span):
                    commands.append(Command(number, span.strip(), stock))
        previous_blank = not line.strip()
    return commands


def split_command(text: str) -> List[List[str]]:
    """``a && b  # comment`` -> [[a...], [b...]], leading VAR=value assignments dropped."""
    words = shlex.split(text, comments=True)
    parts: List[List[str]] = [[]]
    for word in words:
        if word in ("&&", ";", "||"):
            parts.append([])
        else:
            parts[-1].append(word)
    result = []
    for part in parts:
        while part and re.match(r"^[A-Za-z_][A-Za-z0-9_]*=", part[0]):
            part = part[1:]
        if part:
            result.append(part)
    return result


def console_scripts() -> Dict[str, str]:
    """name -> "module:function" from setup.py's entry_points (read, not executed)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    entries = ast.literal_eval(value)
                    return {e.split("=")[0].strip(): e.split("=")[1].strip() for e in entries}
    raise AssertionError("setup.py: no console_scripts entry points found")


def make_targets() -> Set[str]:
    return set(re.findall(r"^([A-Za-z][\w.-]*)\s*:(?!=)", (REPO / "Makefile").read_text(), re.M))


def in_readme_env(script: str, timeout: float = HELP_TIMEOUT_S) -> subprocess.CompletedProcess:
    """Run ``script`` in bash at the repo root after ``source activate.bash``, as a reader would."""
    return subprocess.run(["bash", "-c", f"source activate.bash > /dev/null && {script}"], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


def named_paths(argv: Sequence[str]) -> List[str]:
    """Arguments that name repo files the command reads (not outputs, not placeholders)."""
    paths = []
    for i, word in enumerate(argv[1:], start=1):
        if word.startswith("-") or "<" in word or argv[i - 1] in OUTPUT_OPTIONS:
            continue
        if word.startswith(OUTPUT_DIRS) or word.startswith("/"):
            continue
        if "/" in word or re.search(r"\.(ya?ml|pt|py|json|txt|mcap)$", word):
            paths.append(word)
    return paths


@dataclass
class Check:
    """What one command part needs: a --help probe (bash text) and the failures found statically."""
    help_probe: Optional[str]
    problems: List[str]


def check_part(argv: List[str], stock: bool, scripts: Dict[str, str], targets: Set[str]) -> Check:
    exe, args = argv[0], argv[1:]
    problems: List[str] = []
    probe: Optional[str] = None
    if stock:  # runs in ~/ws on a ROS installation: only our own names can be checked here
        if exe == "ros2" and args[:1] in (["run"], ["launch"]) and len(args) >= 3 and args[1] == PACKAGE:
            if args[0] == "run" and args[2] not in scripts:
                problems.append(f"`ros2 run {PACKAGE} {args[2]}`: no such console script in setup.py")
            if args[0] == "launch" and not (REPO / "launch" / args[2]).is_file():
                problems.append(f"launch/{args[2]} does not exist")
        for word in args:
            if word.startswith(PACKAGE + "/") and not (REPO / word[len(PACKAGE) + 1:]).exists():
                problems.append(f"{word}: {word[len(PACKAGE) + 1:]} is not in the repo")
        return Check(None, problems)
    if exe == "make":
        for target in (a for a in args if "=" not in a and not a.startswith("-")):
            if target not in targets:
                problems.append(f"make target {target!r} is not in the Makefile")
        return Check(None, problems)
    if exe in ("source", "."):
        if not args or not (REPO / args[0]).is_file():
            problems.append(f"{args[:1]}: no such file to source")
        return Check(None, problems)
    for path in named_paths(argv):
        if not (REPO / path).exists():
            problems.append(f"{path}: no such file or folder")
    if exe in ("python", "python3", ".venv/bin/python"):
        if args[:1] == ["-m"]:
            probe = f"python -m {shlex.quote(args[1])} --help"
        elif args and args[0].endswith(".py"):
            probe = f"python {shlex.quote(args[0])} --help"
        else:
            problems.append(f"python: expected `-m <module>` or a script, got {args}")
        return Check(probe, problems)
    if exe in scripts:
        probe = (f'[ "$(command -v {exe})" -ef {LIB}/{exe} ] '
                 f'|| {{ echo "{exe} resolves to \'$(command -v {exe})\', not {LIB}/{exe}"; exit 1; }}; '
                 f"{exe} --help")
        return Check(probe, problems)
    problems.append(f"{exe!r} is neither a make target, a python command nor a console script of setup.py")
    return Check(None, problems)


COMMANDS = readme_commands(README.read_text())


def test_readme_has_the_commands_it_documents():
    texts = " | ".join(c.text for c in COMMANDS)
    for expected in ("make demo", "make test", "source activate.bash", "train --config", "calibrate --suite",
                     "evaluate_detectors --quick", "evaluate_agent --model", "python -m wm_monitor.evaluation."):
        assert expected in texts, f"the README parser no longer finds {expected!r}"


@pytest.mark.parametrize("command", COMMANDS, ids=[f"L{c.line}" for c in COMMANDS])
def test_readme_command_resolves(command: Command, built_workspace):
    scripts, targets = console_scripts(), make_targets()
    problems: List[str] = []
    probes: List[str] = []
    for argv in split_command(command.text):
        check = check_part(argv, command.stock_ros, scripts, targets)
        problems += check.problems
        if check.help_probe:
            probes.append(check.help_probe)
    assert not problems, f"{command}: " + "; ".join(problems)
    for probe in probes:
        result = in_readme_env(probe)
        assert result.returncode == 0, (
            f"{command}: `{probe}` exited {result.returncode}:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}")


def test_what_runs_table_lists_exactly_the_console_scripts():
    """The README's table of executables and setup.py's console scripts name the same programs."""
    text = README.read_text()
    section = text.split("## What runs", 1)[1].split("\n## ", 1)[0]
    listed: Set[str] = set()
    for row in section.splitlines():
        if row.startswith("| `"):
            listed |= set(re.findall(r"`(\w+)`", row.split("|")[1]))
    assert listed == set(console_scripts()), (
        f"README 'What runs' vs setup.py: only in README {sorted(listed - set(console_scripts()))}, "
        f"only in setup.py {sorted(set(console_scripts()) - listed)}")


def test_console_scripts_point_at_importable_functions(built_workspace):
    entries = console_scripts()
    checks = "; ".join(f"assert callable(getattr(importlib.import_module({m.split(':')[0]!r}), {m.split(':')[1]!r}))"
                       for m in entries.values())
    result = in_readme_env(f'python -c "import importlib; {checks}"')
    assert result.returncode == 0, result.stderr[-3000:]
    missing = [name for name in entries if not (REPO / LIB / name).is_file()]
    assert not missing, f"not installed in {LIB} (ros2 run's folder): {missing}; `make build`"


def docs_references() -> Dict[str, List[str]]:
    modules: Dict[str, List[str]] = {}
    for doc in [README, *sorted((REPO / "docs").glob("*.md"))]:
        text = doc.read_text()
        for module in re.findall(r"python -m ((?:wm_monitor|sim_bridge|policy_node)[\w.]*)", text):
            modules.setdefault(module, []).append(doc.name)
        for script in re.findall(r"\b(benchmarks/\w+\.py)\b", text):
            modules.setdefault(script, []).append(doc.name)
    return modules


def test_modules_and_scripts_named_in_docs_exist(built_workspace):
    refs = docs_references()
    assert refs, "no `python -m` / benchmarks/ references found in the docs"
    scripts = [r for r in refs if r.endswith(".py")]
    missing = [f"{s} ({', '.join(sorted(set(refs[s])))})" for s in scripts if not (REPO / s).is_file()]
    modules = [r for r in refs if not r.endswith(".py")]
    probe = ("import importlib.util, sys; bad = [m for m in sys.argv[1:] if importlib.util.find_spec(m) is None]; "
             "print(' '.join(bad)); sys.exit(1 if bad else 0)")
    result = in_readme_env(f"python -c {shlex.quote(probe)} " + " ".join(modules))
    if result.returncode != 0:
        missing += [f"python -m {m} ({', '.join(sorted(set(refs[m])))})" for m in result.stdout.split()]
        assert result.stdout.strip(), result.stderr[-3000:]
    assert not missing, f"named in the docs but not there: {missing}"


def test_parser_sees_commands_and_skips_output_and_code():
    text = "\n".join([
        "## Use", "", "    train --config a.yaml   # comment", "    calibrate", "",
        "```", "[ 8.0 s] fault began", "```", "```python", "import os", "```",
        "Options: `python -m x.y --z` and `not a command`.", "## On a stock ROS 2 Jazzy installation", "",
        "    ros2 run wm_monitor demo",
    ])
    found = [(c.text, c.stock_ros) for c in readme_commands(text)]
    assert found == [("train --config a.yaml   # comment", False), ("calibrate", False),
                     ("python -m x.y --z", False), ("ros2 run wm_monitor demo", True)]
    assert split_command("A=1 make test PYTEST_ARGS=\"-k x\" && source b  # c") == [
        ["make", "test", "PYTEST_ARGS=-k x"], ["source", "b"]]


def test_check_fails_for_a_renamed_module_or_a_removed_script(built_workspace):
    scripts, targets = {"train": "wm_monitor.tools.train:main"}, {"demo"}
    assert check_part(["calibrate", "--suite", "config/detection_suite.yaml"], False, scripts, targets).problems
    assert check_part(["train", "--config", "config/no_such.yaml"], False, scripts, targets).problems
    assert check_part(["make", "nope"], False, scripts, targets).problems
    assert check_part(["ros2", "run", PACKAGE, "nope"], True, scripts, targets).problems
    probe = check_part(["python", "-m", "wm_monitor.no_such_module"], False, scripts, targets).help_probe
    assert in_readme_env(probe, timeout=60).returncode != 0
