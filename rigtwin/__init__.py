"""rigtwin: digital twin of a driveline clunk test rig with CAN acquisition and replay.

The command line (cli, one module per command in commands/). May import every package (twin,
daq, emulator); no package imports it (daq.mcapwrite's version lookup is the known exception
left, see docs/layout-plan.md).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rigtwin")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
