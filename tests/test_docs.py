"""The generated pages (docs/benchmarks.md, docs/configuration.md) cannot drift from their
sources: the committed files must be what benchmarks/make_docs.py renders now."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import make_docs  # noqa: E402

from rfgraph.config import SmootherParams  # noqa: E402


@pytest.mark.parametrize("page", sorted(make_docs.PAGES))
def test_the_committed_page_is_what_the_generator_renders(page: str) -> None:
    committed = (ROOT / "docs" / page).read_text()
    assert committed == make_docs.PAGES[page](), (
        f"docs/{page} is stale: run python benchmarks/make_docs.py and commit it"
    )


SECTIONS = list(make_docs._sections(SmootherParams))


@pytest.mark.parametrize("section", SECTIONS, ids=lambda s: s[1].__name__)
def test_every_parameter_is_documented_with_its_meaning(section) -> None:
    _, cls, fields = section
    docs = make_docs.attribute_docs(cls)
    undocumented = [f.name for f in fields if not docs.get(f.name)]
    assert not undocumented, f"{cls.__name__}: write a docstring under {undocumented}"


def test_the_sections_cover_every_field_once() -> None:
    names = {(cls.__name__, f.name) for _, cls, fields in SECTIONS for f in fields}
    nested = sum(
        dataclasses.is_dataclass(getattr(cls(), f.name))
        for _, cls, _ in SECTIONS
        for f in dataclasses.fields(cls)
    )
    total = sum(len(dataclasses.fields(cls)) for _, cls, _ in SECTIONS)
    assert len(names) == total - nested


def test_every_parameter_appears_in_its_toml_section() -> None:
    page = make_docs.render_configuration()
    for section, cls, fields in SECTIONS:
        heading = f"## `[{section}]`: `{cls.__name__}`" if section else "## Top level"
        assert heading in page
        for f in fields:
            assert f"| `{f.name}` |" in page


def test_the_benchmark_page_shows_the_figures_of_its_json(tmp_path: Path) -> None:
    results = tmp_path / "results"
    results.mkdir()
    accuracy = json.loads((make_docs.RESULTS / "accuracy.json").read_text())
    accuracy["methods"]["rfgraph-batch"]["emitter_rmse_m"] = 123.456
    accuracy["goals"]["rfgraph-batch efficiency, sigma <= 10 ns, no outliers"]["met"] = False
    (results / "accuracy.json").write_text(json.dumps(accuracy))
    page = make_docs.render_benchmarks(results)
    assert "| rfgraph-batch | 123.46 |" in page
    assert (
        "| rfgraph-batch efficiency, sigma <= 10 ns, no outliers | 0.985 | <= 1.25 | **no** |"
        in page
    )
    assert "## Speed" not in page  # no speed.json: no section, rather than figures from nowhere


def test_check_mode_reports_a_stale_page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(make_docs, "DOCS", tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n{make_docs.README_BEGIN}\nold\n{make_docs.README_END}\n")
    monkeypatch.setattr(make_docs, "README", readme)
    assert make_docs.main(["--check"]) == 1
    assert make_docs.main([]) == 0
    assert make_docs.main(["--check"]) == 0
    assert "old" not in readme.read_text() and "| rfgraph-batch |" in readme.read_text()


def test_the_readme_results_are_what_the_generator_renders() -> None:
    text = make_docs.README.read_text()
    assert text == make_docs.readme_with_results(text), (
        "README.md's results block is stale: run python benchmarks/make_docs.py and commit it"
    )
    assert "| rfgraph-batch |" in text.split(make_docs.README_BEGIN, 1)[1]
