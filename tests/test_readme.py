"""The README's examples run as written, and the commands, options and links it shows exist
(so the README cannot drift from the code)."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from rfgraph.datasets import preset, write_scenario_log

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_api_example_runs(tmp_path, monkeypatch, capsys):
    block = re.search(
        r"## The API in a dozen lines\n\n```python\n(.*?)```", README.read_text(), re.S
    )
    assert block, "the README lost its API example"
    monkeypatch.chdir(tmp_path)
    write_scenario_log(preset("default", duration=40.0, seed=2), tmp_path / "flight.mcap")
    scope: dict = {}
    exec(compile(block.group(1), str(README), "exec"), scope)
    assert scope["result"].solver.status == "converged"
    assert set(scope["now"].emitters) == {"e0", "e1", "e2", "e3"}
    assert "counts" in capsys.readouterr().out


def test_the_configuration_example_is_a_valid_config():
    import tomllib

    from rfgraph.config import SmootherParams, params_from_dict

    text = README.read_text()
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    params = params_from_dict(SmootherParams, tomllib.loads(block), where="README")
    assert params.online.lag_s == 15.0


def _bash_lines() -> list[str]:
    """The README's shell lines, continuation lines joined to the command they continue."""
    lines: list[str] = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        for line in block.splitlines():
            code = line.split("  #", 1)[0].strip()
            if not code:
                continue
            if code.startswith("rfgraph") or code.startswith("pip") or not lines:
                lines.append(code)
            else:
                lines[-1] += " " + code
    return lines


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    from rfgraph.cli import build_parser

    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_command_and_option_the_readme_shows_exists():
    subcommands = _subcommands()
    shown = [line for line in _bash_lines() if line.startswith("rfgraph ")]
    assert {line.split()[1] for line in shown} >= {"simulate", "inspect", "solve"}
    for line in shown:
        name = line.split()[1]
        assert name in subcommands, f"README shows `rfgraph {name}`, which does not exist"
        known = {s for a in subcommands[name]._actions for s in a.option_strings}
        for option in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", line):
            assert option in known, f"README shows `rfgraph {name} {option}`, unknown"


def test_the_presets_the_readme_lists_exist():
    from rfgraph.datasets import preset_names

    line = next(line for line in _bash_lines() if "--preset" in line)
    listed = re.search(r"--preset ([\w|]+)", line).group(1).split("|")
    assert set(listed) == set(preset_names())


def test_the_two_commands_are_what_ci_runs():
    lines = _bash_lines()
    assert lines[:2] == ["pip install -e . && rfgraph demo", "pip install -e '.[test]' && pytest"]
    ci = (README.parent / ".ci" / "run").read_text()
    assert "pip install -e '.[test]' && pytest" in ci


LINKS = sorted(set(re.findall(r"\]\(([^)#:]+)\)", README.read_text())))


@pytest.mark.parametrize("target", LINKS)
def test_the_readme_links_to_files_that_exist(target):
    path = README.parent / target
    if target == "docs/log-format.md" and not path.exists():
        pytest.skip("docs/log-format.md comes from the reader's branch (the v1 contract)")
    assert path.exists(), f"README links to {target}, which does not exist"
