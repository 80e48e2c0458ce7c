"""Sphinx configuration of the shiftbench documentation: ``sphinx-build -W docs docs/_build``.

The pages are the Markdown files of this folder (myst-parser); the CLI reference is generated from the
parsers (sphinx-argparse), the API reference from the docstrings (autodoc).
"""
import os
import sys
from importlib.metadata import version as _version

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))   # _cli.py: the parser of the CLI reference

project = "shiftbench"
author = "the shiftbench developers"
copyright = "2026, the shiftbench developers"
release = _version("shiftbench")

extensions = ["myst_parser", "sphinxarg.ext", "sphinx.ext.autodoc", "sphinx.ext.mathjax"]
source_suffix = {".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build"]
myst_heading_anchors = 3          # the pages link to each other's sections by their slugs
myst_enable_extensions = ["dollarmath"]
html_theme = "furo"
html_title = "shiftbench"
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True}
nitpicky = False   # a role naming an object outside the documented API stays plain text


def _docstring_to_rst(app, what, name, obj, options, lines):
    """The docstrings are plain text with reST roles: |x| is an absolute value there, not a substitution."""
    from _cli import escape_bars
    lines[:] = [escape_bars(line) for line in lines]


def setup(app):
    app.connect("autodoc-process-docstring", _docstring_to_rst)
