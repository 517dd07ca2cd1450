"""Sphinx configuration of the fpd_control documentation.

Build: ``python -m sphinx -W -b html docs docs/_build/html`` (after
``python -m pip install -e ".[test,docs]"``). ``-W`` turns every warning into an error, as CI
runs it (``tests/test_docs.py``).
"""

import os
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "_ext"))

import fpd_control  # noqa: E402

project = "fpd_control"
author = "fpd_control developers"
copyright = "fpd_control developers"
release = version = fpd_control.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx-mathjax-offline",  # MathJax shipped with the site: equations render offline
    "numpydoc",
    "sphinx_gallery.gen_gallery",
    "fpd_docs",
]

templates_path = ["_templates"]
exclude_patterns = [
    "_build",
    "_generated",
    "api_sections.rst",
    "auto_examples/*.ipynb",
    "auto_examples/*.py",
    "auto_examples/*.zip",
    "auto_examples/*.json",
    "auto_examples/*.md5",
    "auto_examples/_out",
]
default_role = "code"

# API reference: autosummary pages of every public name, numpydoc docstrings
autosummary_generate = ["api.rst", "api_sections.rst"]
autosummary_imported_members = True
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks = set()

# Gallery: every script of examples/, executed, with its figures and printed output
sphinx_gallery_conf = {
    "examples_dirs": "../examples",
    "gallery_dirs": "auto_examples",
    "filename_pattern": r".*\.py",
    "reset_argv": "fpd_docs.reset_argv",
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "image_scrapers": ("matplotlib",),
    "capture_repr": (),
    "show_memory": False,
    "show_signature": False,
    "default_thumb_file": None,
    "min_reported_time": 0,
    "write_computation_times": False,
}

# HTML: the pydata theme, as python-control, numpy and scipy use it; nothing fetched remotely
html_theme = "pydata_sphinx_theme"
html_title = f"fpd_control {release}"
html_static_path = ["_static"]
html_css_files = ["fpd.css"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 4,
    "secondary_sidebar_items": ["page-toc"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
# The section navigation (the primary sidebar) only where a section has pages: the API
# reference and the gallery. Every other page of docs/ is a single page, whose sidebar would
# be an empty "Section Navigation" heading (tests/test_docs.py checks that none is).
SECTIONS = {"api"}
html_sidebars = {
    page.stem: []
    for page in pathlib.Path(__file__).parent.glob("*.rst")
    if page.stem not in SECTIONS
}
html_show_sourcelink = False
# "On this page" of an API page lists its members as "kl_rate", not "DistributedFPD.kl_rate"
toc_object_entries_show_parents = "hide"
math_number_all = False

# Temporary (listed for the owners of distributed.py): its docstrings write shapes as
# "(m_i, |W_i|)", which reST reads as a substitution; define it to print as written.
rst_prolog = r"""
.. |W_i| replace:: \|W_i\|
"""
