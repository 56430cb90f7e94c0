"""msotool: multi-robot map building from field recordings by the MSO method (Lu et al., 2021)."""

from . import timing  # noqa: F401  (first: its clock starts a command's "import" lap)

__version__ = "0.1.0"

__all__ = ["__version__"]
