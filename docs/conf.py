"""Sphinx configuration of ssdm's documentation site.

Build it with ``sphinx-build -W --keep-going -b html docs docs/_build/html`` (``pip install -e ".[docs]"``): the
pages are Markdown (myst-parser), the API reference is generated from the docstrings (autodoc, Google-style
sections through napoleon), and any warning (a broken link, a missing cross-reference, a docstring autodoc cannot
read) fails the build.
"""

from __future__ import annotations

import sys
from importlib import metadata, util
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # zoo, datamodules and ssdm_lightning from this checkout, installed or not

project = "ssdm"
author = "ssdm contributors"
try:
    release = metadata.version("ssdm")
except metadata.PackageNotFoundError:  # a source tree that is not installed
    release = "0+unknown"
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "myst_parser",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store"]

# Markdown: explicit heading anchors (``[text](page.md#a-heading)``) down to level 3; every cross-reference must
# resolve (a missing one is a warning, so an error under -W)
myst_heading_anchors = 3
myst_enable_extensions = ["colon_fence"]

# API reference
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
# methods that override Lightning's or torch's without a docstring of their own would show theirs (with roles
# and labels of those projects' docs that do not resolve here)
autodoc_inherit_docstrings = False
autodoc_typehints = "description"
napoleon_google_docstring = True
napoleon_numpy_docstring = False
napoleon_use_rtype = False
# optional extras that may be absent where the docs are built (the modules import them lazily or guard them)
autodoc_mock_imports = [name for name in ("numba", "onnxruntime", "onnx") if util.find_spec(name) is None]

html_theme = "alabaster"
html_title = f"ssdm {release}"
html_static_path: list[str] = []
