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
    "PR01",  # every parameter documented
    "PR07",  # parameter descriptions
    "RT01",  # returns section
    "RT02",  # return name and type
    "RT03",  # return description
    "SA01",  # see also section
}


def _data_attributes() -> set[str]:
    """Name patterns of the documented data: module constants, class and
    instance attributes, named-tuple fields.

    numpydoc validates these against their value's type's docstring (the
    docstring of ``tuple``, ``int``, ``None``, a named tuple's "Alias for
    field number 0"), not their own ``#:`` comment or the class's
    Attributes section, so they are left out of the validation.
    """
    import importlib
    import inspect
    import pkgutil

    from sphinx.pycode import ModuleAnalyzer

    import handtool

    methods = (property, classmethod, staticmethod)
    names = set()
    for info in pkgutil.walk_packages(handtool.__path__, prefix="handtool."):
        if any(part.startswith("_") for part in info.name.split(".")[1:]):
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if inspect.isclass(obj):
                attrs = {
                    attr
                    for attr, value in vars(obj).items()
                    if not inspect.isfunction(value) and not isinstance(value, methods)
                }
                # instance attributes documented with a #: comment in a method
                commented = ModuleAnalyzer.for_module(obj.__module__).find_attr_docs()
                attrs.update(a for owner, a in commented if owner == obj.__qualname__)
                names.update(
                    rf"\.{name}\.{attr}$" for attr in attrs if not attr.startswith("_")
                )
            elif not callable(obj) and not inspect.ismodule(obj):
                names.add(rf"\.{name}$")
    return names


numpydoc_validation_exclude = _data_attributes()
