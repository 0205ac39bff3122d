"""handtool: learn the map from a surgeon's hand to a surgical instrument."""

__version__ = "0.1.0.dev0"
__all__ = ["__version__"]
