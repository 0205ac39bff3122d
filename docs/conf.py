"""Sphinx configuration for the handtool docs (built with -W by `make test`)."""

project = "handtool"
author = "The handtool developers"
extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "numpydoc",
    "myst_parser",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build"]
autosummary_generate = True
# sklearn's generated set_*_request methods document themselves with links
# into sklearn's own docs, which a build without network cannot resolve.
autodoc_default_options = {
    "members": True,
    "inherited-members": False,
    "exclude-members": ",".join(
        f"set_{m}_request"
        for m in (
            "fit",
            "transform",
            "predict",
            "score",
            "partial_fit",
            "inverse_transform",
            "split",
        )
    )
    + ",set_output",
}
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
myst_heading_anchors = 3
html_theme = "alabaster"
nitpicky = False
suppress_warnings = ["myst.header"]
