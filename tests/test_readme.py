"""The README's API example runs as written (so the README cannot drift from the API)."""

from __future__ import annotations

import re
from pathlib import Path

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
