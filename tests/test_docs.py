"""The documentation: a short README, a site that builds without a warning, a CLI reference that is the parsers',
an API reference that names every module, and the generated pages written only when asked."""
import argparse
import html
import importlib
import pathlib
import pkgutil
import re
import subprocess
import sys

import pytest

from shiftbench.tools.cli import COMMANDS, build_parser, reference_parser

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_the_readme_is_short_and_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.encode()) <= 12 * 1024
    quick = text.split("## Quick start", 1)[1]
    block = quick.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert block == ['pip install . && shiftbench demo', 'pip install ".[test]" && python -m pytest -q']
    assert not re.search(r"\bissue \d+", text), "no project history in the README"


def test_every_markdown_link_of_the_readme_names_a_file_of_the_repository():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    assert len(links) >= 10
    for link in links:
        assert (ROOT / link).exists(), link


def test_every_library_module_is_in_the_api_reference():
    api = (DOCS / "api.md").read_text(encoding="utf-8")
    listed = set(re.findall(r"\.\. automodule:: (\S+)", api))
    modules = {"shiftbench." + p.stem for p in (ROOT / "core").glob("*.py") if p.stem != "__init__"}
    for package in ("shiftbench.plant", "shiftbench.tcu", "shiftbench.dbc", "shiftbench.tools"):
        path = importlib.import_module(package).__path__
        modules |= {m.name for m in pkgutil.walk_packages(path, package + ".")
                    if not m.ispkg and ".subcommands." not in m.name}
    assert listed == modules


def _options(parser):
    """{command: set of option strings} of a parser with every subcommand."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {name: {s for a in p._actions for s in a.option_strings} for name, p in sub.choices.items()}


def test_the_reference_parser_is_what_each_command_parses():
    """The CLI reference is built from ``reference_parser``: every command with the options ``--help`` lists."""
    every = _options(reference_parser())
    assert set(every) == set(COMMANDS)
    for command in COMMANDS:
        assert every[command] == _options(build_parser(command))[command], command


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """The site built as the README says, warnings as errors (a fresh build: no cached environment)."""
    pytest.importorskip("sphinx", reason="the docs tools come with the test extras: pip install '.[test]'")
    out = tmp_path_factory.mktemp("site")
    run = subprocess.run([sys.executable, "-m", "sphinx", "-W", "-E", "-q", "-b", "html", str(DOCS), str(out)],
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    return out


def test_the_site_builds_without_a_warning_and_has_every_page(site):
    pages = {p.stem for p in DOCS.glob("*.md")}
    assert {p.stem for p in site.glob("*.html")} >= pages | {"index", "genindex"}
    index = (site / "index.html").read_text(encoding="utf-8")
    for page in pages - {"index"}:   # every page is in a table of contents
        assert f'href="{page}.html"' in index, page


def test_the_cli_reference_shows_every_command_and_option(site):
    text = html.unescape(re.sub(r"<[^>]+>", "", (site / "cli.html").read_text(encoding="utf-8")))
    for command, options in _options(reference_parser()).items():
        assert f"shiftbench {command}" in text, command
        for option in options:
            assert option in text, (command, option)


def test_docgen_prints_unless_told_where_to_write(tmp_path):
    """Run from an installed package it rewrote the docs of the package (issue 20's faults-matrix defect)."""
    from shiftbench.tools import docgen
    before = {name: (DOCS / name).read_bytes() for name in docgen.SECTIONS}
    out = subprocess.run([sys.executable, "-m", "shiftbench.tools.docgen"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "## Signals" in out.stdout and "## Every parameter" in out.stdout
    assert {name: (DOCS / name).read_bytes() for name in docgen.SECTIONS} == before
    for name in docgen.SECTIONS:
        (tmp_path / name).write_text(f"# {name}\n\nintro\n\n{docgen.SECTIONS[name][0]}\n\nold\n")
    out = subprocess.run([sys.executable, "-m", "shiftbench.tools.docgen", "--docs", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    for name, (heading, generate) in docgen.SECTIONS.items():
        assert (tmp_path / name).read_text() == f"# {name}\n\nintro\n\n" + generate()
    missing = subprocess.run([sys.executable, "-m", "shiftbench.tools.docgen", "--docs", str(tmp_path / "none")],
                             capture_output=True, text=True, timeout=120)
    assert missing.returncode == 2 and len(missing.stderr.strip().splitlines()) == 1
