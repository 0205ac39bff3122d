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

# numpydoc validates every documented object's docstring; a failed check is a
# warning, and `make test` builds with -W. "all" followed by codes means all
# checks but those: the ones the docstrings do not meet yet (as of issue 11),
# to be removed from this set as they are met.
numpydoc_validation_checks = {
    "all",
    "ES01",  # extended summary
    "EX01",  # examples section
    "GL02",  # closing quotes on their own line
    "GL07",  # section order
    "GL08",  # a docstring on every member
    "PR01",  # every parameter documented
    "PR02",  # no unknown parameters
    "PR03",  # parameter order
    "PR04",  # parameter types
    "PR07",  # parameter descriptions
    "PR08",  # descriptions start with a capital
    "RT01",  # returns section
    "RT02",  # return name and type
    "RT03",  # return description
    "SA01",  # see also section
    "SS03",  # summary ends with a period
    "SS05",  # summary starts with an infinitive
    "SS06",  # one-line summary
}
