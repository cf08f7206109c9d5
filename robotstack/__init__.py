"""robotstack: a control stack for a research powered wheelchair.

The top level holds what every room shares: pose and time types, geometry, TUM trajectories,
configuration, the plugin manager and the CLI. See ``docs/`` and the design notes.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("robotstack")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
