"""Sphinx configuration of the deepc-traffic documentation.

Build with warnings as errors (as the tests and CI do)::

    python -m sphinx -W -b html docs docs/_build/html
"""
import os
import sys

# The packages are normally installed (``pip install -e .[docs]``); putting the
# repository root first also lets a plain checkout build the API pages.
sys.path.insert(0, os.path.abspath(os.path.join(os.path.dirname(__file__), "..")))

project = "deepc-traffic"
author = "deepc-traffic contributors"
copyright = "deepc-traffic contributors, MIT licence"
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
]

root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]
templates_path = []
html_static_path = []
html_theme = "alabaster"
html_title = "deepc-traffic"

# -- autodoc -----------------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "none"           # the numpydoc sections already give the types
autodoc_default_options = {"show-inheritance": True}

# -- numpydoc ------------------------------------------------------------------
# autodoc ``:members:`` lists the members; numpydoc's own member tables would
# document every method and attribute a second time (duplicate-object warnings).
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
# Keep numpydoc's docstring validation off: the docstrings are checked by the
# -W build itself, and the short one-line helpers carry no Parameters section.
numpydoc_validation_checks = set()
