"""Sphinx configuration of tractionlab's documentation (``make docs``).

The build needs no network: the intersphinx inventories are in ``_intersphinx/`` (see its
README), the API reference is generated from ``tractionlab.__all__`` (``_ext/apigen.py``) and
the gallery's scripts (``examples/gallery``) run at build time.
"""

from __future__ import annotations

import doctest
import os
import sys
import warnings
from pathlib import Path

import tractionlab

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))

project = "tractionlab"
author = "the tractionlab developers"
copyright = "2025, the tractionlab developers"
release = tractionlab.__version__
version = ".".join(release.split(".")[:2])

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.doctest",
    "sphinx.ext.intersphinx",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "apigen",
]

source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
templates_path = ["_templates"]
exclude_patterns = [
    "_build",
    "README_front_page.md",  # the README's next front page, not a page of the docs
    "paper-notes.md",  # included by guide/paper-notes.md
    "_intersphinx/README.md",
    "figures/**",
    "gallery/*.ipynb",
    "**/sg_execution_times.rst",
    "sg_execution_times.rst",
]
default_role = "code"  # `x` is code, as in the README; cross-references use explicit roles

# -- autodoc, autosummary, numpydoc ------------------------------------------------------------
# The pages that apigen writes at builder-inited (after Sphinx has listed the sources, so they
# are named here rather than found); a hand-written page with an autosummary goes here too.
autosummary_generate = ["api/public.rst", "api/modules.rst"]
autosummary_imported_members = True
autodoc_typehints = "none"  # the numpydoc Parameters sections carry the types and units
autodoc_member_order = "bysource"
autodoc_preserve_defaults = True
numpydoc_show_class_members = False  # autodoc's :members: lists them (no stub-less tables)
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = True
numpydoc_xref_ignore = {
    "optional",
    "default",
    "of",
    "or",
    "and",
    "shape",
    "array_like",
    "array-like",
    "like",
    "any",
    "floats",
    "ints",
    "bools",
    "strings",
    "arrays",
    "pairs",
    "scalars",
    "None",
}
numpydoc_xref_aliases = {
    # numpydoc links these to numpy's glossary, and no numpy inventory can be had offline
    "array_like": "array_like",
    "array-like": "array-like",
    "Path": "pathlib.Path",
    "Robot": "tractionlab.Robot",
    "Leg": "tractionlab.Leg",
    "Reference": "tractionlab.Reference",
    "Disturbance": "tractionlab.Disturbance",
    "LegPlant": "tractionlab.LegPlant",
    "RobotPlant": "tractionlab.RobotPlant",
    "CILC": "tractionlab.CILC",
    "Prescription": "tractionlab.Prescription",
    "TractionProfile": "tractionlab.TractionProfile",
}

# -- intersphinx: only inventories kept in the repository (no network at build time) -------------
intersphinx_mapping = {
    "python": ("https://docs.python.org/3.11/", str(HERE / "_intersphinx" / "python.inv")),
    "scipy": ("https://docs.scipy.org/doc/scipy-1.10.1/", str(HERE / "_intersphinx" / "scipy.inv")),
    # numpy, matplotlib: no inventory can be had offline (see _intersphinx/README.md)
}
intersphinx_timeout = 1

# -- doctest (``make docs`` runs ``-b doctest``: the guide's printed results are compared) -----
doctest_global_setup = """
import warnings
warnings.simplefilter("ignore")  # the paper's leg warns by design (AnthropometryWarning)
from tractionlab import *  # the docstrings' examples use the public names as their modules do
"""
doctest_test_doctest_blocks = "default"
# The messages of documented errors are compared too (no IGNORE_EXCEPTION_DETAIL).
doctest_default_flags = doctest.ELLIPSIS | doctest.DONT_ACCEPT_TRUE_FOR_1

# -- math: MathJax from its CDN by default; TRACTIONLAB_MATHJAX points at a local copy offline --
if os.environ.get("TRACTIONLAB_MATHJAX"):
    mathjax_path = os.environ["TRACTIONLAB_MATHJAX"]

# -- gallery ---------------------------------------------------------------------------------
sphinx_gallery_conf = {
    "examples_dirs": str(HERE.parent / "examples" / "gallery"),
    "gallery_dirs": "gallery",
    "filename_pattern": r"/plot_",  # every script is executed
    "within_subsection_order": "FileNameSortKey",
    "abort_on_example_error": True,
    "only_warn_on_example_error": False,
    "remove_config_comments": True,
    "download_all_examples": False,
    "show_memory": False,
    "write_computation_times": False,
    "min_reported_time": 1e9,  # timings of a shared machine are no figures
    "reference_url": {"tractionlab": None},
    "doc_module": ("tractionlab",),
    "backreferences_dir": "api/generated/backrefs",
    "matplotlib_animations": False,
    "image_scrapers": ("matplotlib",),
    "capture_repr": (),  # a cell's last value (a Legend, a Colorbar) is no output worth showing
}

# -- HTML --------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"tractionlab {release}"
html_static_path = ["_static"]
html_css_files = ["tractionlab.css"]
html_logo = None
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "header_links_before_dropdown": 6,
    "navbar_end": ["navbar-icon-links"],
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version"],
    "secondary_sidebar_items": ["page-toc", "sourcelink"],
}
html_sidebars: dict[str, list[str]] = {"index": [], "getting-started": []}
html_show_sourcelink = True
html_copy_source = True

myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3

# Warnings of our own tools stay errors (-W); numba and matplotlib are quiet in the build.
warnings.filterwarnings("ignore", category=UserWarning, message="Matplotlib is currently using agg")
