"""Sphinx configuration of the complementarity-gym documentation site.

Build it with ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (the
``docs`` extra: ``pip install -e ".[docs]"``). Sphinx, MyST and furo: Gymnasium's stack.
The environment pages are generated at build time from ``envs.ComplementarityArmEnv``'s
docstring and each id's spaces (``docs/_ext/env_pages.py``), so page and code cannot
disagree; the API reference comes from the docstrings (autodoc, autosummary).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path[:0] = [str(ROOT), str(DOCS / "_ext")]
# the API pages import every module; none of them compiles a kernel at import, but keep
# numba's compile notices out of the build log
os.environ.setdefault("CGYM_QUIET_COMPILE", "1")

project = "complementarity-gym"
author = "complementarity-gym contributors"
copyright = "2026, " + author

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "env_pages",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "README-draft.md", "Thumbs.db", ".DS_Store"]

myst_enable_extensions = ["colon_fence", "dollarmath", "deflist", "attrs_inline"]
myst_heading_anchors = 3

# Every warning is an error in the documented build (-W): a broken cross-reference, a
# missing page or an include that no longer resolves stops it. Nothing is suppressed.
nitpicky = False  # the docstrings name numpy/numba types that have no intersphinx target

autosummary_generate = True
autosummary_imported_members = False
# a package page lists its modules; each object is documented once, in its own module
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": False,
                           "ignore-module-all": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the docstrings give shapes and units in the text
autodoc_inherit_docstrings = False  # not Gymnasium's text for reset/step
# the heavy optional dependencies stay importable lazily; the library imports them inside
# functions, so no mock is needed

html_theme = "furo"
html_title = "complementarity-gym"
html_static_path: list[str] = []
html_theme_options = {"navigation_with_keys": True}
