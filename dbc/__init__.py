"""The rig's CAN database (``rig.dbc``), installed as the package ``daq.dbc``.

The file stays in the top-level ``dbc/`` folder of the source tree; pyproject maps it to
``daq.dbc`` (package-dir), and :data:`daq.schema.DEFAULT_DBC` finds it with importlib.resources.
"""
