"""handtool: learn the map from a surgeon's hand to a surgical instrument.

``handtool.save_model`` / ``handtool.load_model`` / ``handtool.read_model_card``
(the model file, :mod:`handtool.estimators`) are imported on first use, so
``import handtool`` stays light.
"""

__version__ = "0.1.0.dev0"
__all__ = ["__version__", "load_model", "read_model_card", "save_model"]

_LAZY = {"load_model", "read_model_card", "save_model"}


def __getattr__(name: str):
    if name in _LAZY:
        from . import estimators

        return getattr(estimators, name)
    raise AttributeError(f"module 'handtool' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | _LAZY)
