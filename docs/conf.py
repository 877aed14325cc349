"""Sphinx configuration of the flutter-env documentation site (``make docs``)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the checkout's own code, installed or not
sys.path.insert(0, str(Path(__file__).resolve().parent / "_ext"))
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import flutter_env  # noqa: E402

project = "flutter-env"
author = "flutter-env developers"
copyright = "flutter-env developers"
release = flutter_env.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "sphinxarg.ext",
    "flutter_docs",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# result folders hold data and figures; their aggregate tables are included into pages, not pages themselves
exclude_patterns = ["_build", "_ext", "Thumbs.db", ".DS_Store", "learning/*/aggregate.md"]

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

# the project's docstrings are numpydoc (``Parameters`` / ``----------``)
napoleon_numpy_docstring = True
napoleon_google_docstring = False
napoleon_use_rtype = False
napoleon_use_ivar = True  # ``Attributes`` as fields: no second description of an attribute autodoc also finds

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_preserve_defaults = True
# an override without a docstring shows none rather than its base class's (Gymnasium's are Google style)
autodoc_inherit_docstrings = False
autoclass_content = "class"

html_theme = "furo"
html_title = f"flutter-env {release}"
html_static_path: list[str] = []
