"""Sphinx configuration of the flatctl site (``sphinx-build -W docs docs/_build/html``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

from flatctl_docs import write_api_index  # noqa: E402

import flatctl  # noqa: E402

project = "flatctl"
author = "the flatctl authors"
copyright = "2026, the flatctl authors"
release = version = flatctl.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax 3 from the package: formulas render with no network
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "flatctl_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "auto_examples/*.ipynb", "examples/*"]
templates_path = ["_templates"]

# Math: MathJax from the sphinx-mathjax-offline package, copied into _static/mathjax at build time
# (the page never loads a script from outside the site; tests/test_docs.py checks it).
mathjax_path = "mathjax/tex-chtml.js"

# MyST: $...$ math in Markdown pages, ::: fences, heading anchors for cross-page links.
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# API reference: one page per public name, generated from the code (write_api_index lists
# flatctl.__all__ and the registered plug-ins, so a new public name cannot be left out).
write_api_index(HERE / "api.rst")
autosummary_generate = True
autosummary_imported_members = True
autodoc_default_options = {"members": True, "inherited-members": False, "show-inheritance": True}
autodoc_typehints = "none"  # numpydoc sections carry the types, with units and shapes
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_validation_checks: set[str] = set()

# Gallery: every example runs at build time; its figures and printed output go into the page.
sphinx_gallery_conf = {
    "examples_dirs": str(HERE / "examples"),
    "gallery_dirs": str(HERE / "auto_examples"),
    "filename_pattern": r"/plot_",
    "download_all_examples": False,
    "remove_config_comments": True,
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "within_subsection_order": "flatctl_docs.GalleryOrder",  # a newcomer's path, paper first
    "show_memory": False,
    "write_computation_times": False,  # its page loads scripts from outside the site
    "plot_gallery": "True",
    # Examples are re-run only when their source changed, unless FLATCTL_DOCS_RERUN=1 (what
    # tests/test_docs.py sets, so a library change that breaks an example fails the suite).
    "run_stale_examples": os.environ.get("FLATCTL_DOCS_RERUN") == "1",
}

html_theme = "pydata_sphinx_theme"
html_title = f"flatctl {release}"
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": [],
}
html_static_path: list[str] = []
html_show_sourcelink = False
