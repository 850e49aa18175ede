"""The project's one error root, shared by every package (a leaf: it imports nothing).

:class:`daq.errors.DaqError` and :class:`twin.errors.TwinError` subclass it, so the CLI reports
any project error with one ``except RigtwinError``. It lives in ``rigtwin`` (whose
``__init__`` stays import-light) and is the one module every layer may import
(``tools/check_imports.py``).
"""


class RigtwinError(Exception):
    """Root of every error the project raises on purpose (its message names what is at fault)."""
