"""Optional dependencies (pyproject extras): import one, or fail with one line naming the extra.

Code that needs an extra calls :func:`require_extra` where the feature starts, not at module
import, so the rest of the command line works without it::

    asammdf = require_extra("asammdf", "mf4", "MF4 export")           # lazy: the mf4 extra
    distributed = require_extra("dask.distributed", "dask", "sweep --dask")

A missing module raises :class:`MissingExtraError` (a DaqError, so ``run_reporting_errors``
prints it as ``rigtwin CMD: error: ...`` with exit 1), never a ModuleNotFoundError traceback.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from daq.errors import DaqError

DISTRIBUTION = "rigtwin"


class MissingExtraError(DaqError):
    """An optional dependency is not installed; the message names the extra that brings it."""

    def __init__(self, what: str, module: str, extra: str, reason: str) -> None:
        super().__init__(f"{what} needs the optional dependency {module!r} ({reason}); "
                         f"install it with: pip install '{DISTRIBUTION}[{extra}]'")
        self.what = what
        self.module = module
        self.extra = extra


def require_extra(module: str, extra: str, what: str) -> ModuleType:
    """Import ``module`` (dotted name) and return it.

    Parameters
    ----------
    module : the module the feature needs, e.g. ``"asammdf"`` or ``"dask.distributed"``
    extra : the pyproject extra that installs it, e.g. ``"mf4"``
    what : the feature, for the message, e.g. ``"MF4 export"``

    Raises
    ------
    MissingExtraError
        ``module`` (or a module it needs) is not installed, or fails to import.
    """
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        missing = exc.name or module
        reason = "not installed" if missing == module or module.startswith(missing + ".") \
            else f"it needs {missing!r}, not installed"
        raise MissingExtraError(what, module, extra, reason) from exc
    except ImportError as exc:  # installed but broken (a missing shared library, a bad version)
        raise MissingExtraError(what, module, extra, f"cannot be imported: {exc}") from exc
