"""Sphinx configuration of armtrack's documentation.

Build (from the root of a checkout, after ``pip install -e '.[docs]'``)::

    sphinx-build -W --keep-going -b html docs docs/_build/html

``-W`` turns every warning into an error and ``nitpicky`` makes every
unresolved cross-reference a warning, so a renamed function breaks the build
instead of leaving a dead link.  The gallery (``examples/``) is executed
during the build; ``-D plot_gallery=0`` skips it while writing prose.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
os.environ.setdefault("MPLBACKEND", "Agg")

import armtrack  # noqa: E402

project = "armtrack"
author = "the armtrack developers"
copyright = "2026, the armtrack developers"
version = release = armtrack.__version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_click",
    "sphinx_gallery.gen_gallery",
    "armtrack_docs",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "auto_examples/*.ipynb", "auto_examples/*.py",
                    "auto_examples/*.zip", "auto_examples/*.json", "auto_examples/*.md5"]
templates_path = ["_templates"]
smartquotes = False            # defaults such as "rk4" are values: keep their straight quotes
default_role = "code"          # `x` is inline code, as in the docstrings' habit of ``x``

# Every cross-reference must resolve.  The ignores below are the only exceptions,
# each with its reason (there is no network at build time, so no intersphinx).
nitpicky = True
nitpick_ignore_regex = [
    # Private objects (a leading underscore anywhere in the path) are not documented:
    # docstrings may still name them (the Numba kernels behind a function, a helper that
    # does the work) and then show the name as text.
    (r"py:.*", r"(.*\.)?_[A-Za-z0-9]\w*(\..*)?"),
    # Third-party and standard-library types in signatures and docstrings: no
    # intersphinx inventory can be fetched here, and they are not ours to document.
    (r"py:.*", r"(numpy|np|scipy|numba|nb|matplotlib|click|pathlib|typing|collections|dask|distributed"
               r"|concurrent|os|enum|dataclasses|types|trimesh|coal|yourdfpy|viser|rich|sqlite3"
               r"|threading|multiprocessing|zipfile|io|abc|contextlib)(\..*)?"),
    (r"py:.*", r"(ndarray|array_like|ArrayLike|Generator|SeedSequence|Path|PathLike|Callable|Sequence|Mapping"
               r"|Iterable|Iterator|Any|Protocol|Literal|ClassVar|Self|TypeVar|NDArray|DTypeLike|Enum|IntFlag"
               r"|Figure|Axes|Client|Future|CPUDispatcher|Dispatcher|FunctionType)"),
]

# -- autodoc / autosummary / numpydoc -----------------------------------------------------------
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"member-order": "bysource", "undoc-members": True}
autodoc_typehints = "signature"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True          # show `dt=1e-3`, not the float's repr of a computed default
autodoc_inherit_docstrings = False        # a subclass's undocumented override is not its parent's
numpydoc_show_class_members = False       # members are documented in full by autodoc
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False          # "(B, n) ndarray" is a shape, not a class to link
numpydoc_validation_checks: set = set()

# -- examples: sphinx-gallery -------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",            # every plot_*.py is executed
    "abort_on_example_error": False,          # report every failing example ...
    "only_warn_on_example_error": False,      # ... and fail the build
    "within_subsection_order": "FileNameSortKey",
    "download_all_examples": False,
    "remove_config_comments": True,
    "min_reported_time": 0,
    "show_memory": False,
    "show_signature": False,
    "reset_modules": ("matplotlib",),
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "doc_module": ("armtrack",),
    "reference_url": {"armtrack": None},
    "write_computation_times": True,
}

# -- HTML -----------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"armtrack {release}"
html_static_path = ["_static"]
html_css_files = ["armtrack.css"]
html_show_sourcelink = False
html_theme_options = {
    "github_url": "https://github.com/armtrack/armtrack",
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "navbar_align": "left",
    "header_links_before_dropdown": 7,
    # Pages of wide tables get the full width (no "on this page" column).
    "secondary_sidebar_items": {"**": ["page-toc"], "reference/index": [], "reference/schema": [],
                                "reference/errors": [], "papers/seed000": [], "papers/seed002": [],
                                "papers/seed003": [], "performance": []},
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
}
html_sidebars = {"index": [], "getting-started": []}

myst_enable_extensions = ["deflist"]
myst_heading_anchors = 3
