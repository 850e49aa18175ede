"""rigtwin: digital twin of a driveline clunk test rig with CAN acquisition and replay."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rigtwin")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
