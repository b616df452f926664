"""Sphinx configuration of the afm-twin documentation.

Build it with ``sphinx-build -W docs docs/_build`` (warnings are errors) after
``pip install ".[docs]"``. The pages are Markdown (MyST); the API reference comes from the
docstrings (numpydoc); the scripts in ``examples/`` become the gallery (shown, not run: the
test suite runs them).
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS))  # validation.py, which writes the generated validation page

import validation  # noqa: E402

project = "afm-twin"
author = "the afm-twin developers"
release = metadata.version("afm-twin")
version = release

extensions = ["myst_parser", "sphinx.ext.autodoc", "sphinx.ext.mathjax", "numpydoc", "sphinx_gallery.gen_gallery"]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "results", "Thumbs.db", ".DS_Store"]

myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3

autodoc_typehints = "none"  # numpydoc's Parameters sections carry the types and units
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False


sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "gallery",
    "filename_pattern": r"^$",  # shown, not executed: tests/examples runs every example
    "plot_gallery": "False",
    "download_all_examples": False,
    "line_numbers": False,
    "remove_config_comments": True,
    "write_computation_times": False,
}

html_theme = "alabaster"
html_title = "afm-twin"
html_static_path: list[str] = []


def setup(app):
    """Write the validation page from the committed results before the pages are read."""
    app.connect("builder-inited", lambda _app: validation.write_page())
