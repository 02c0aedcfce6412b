"""Control laws: one module per law, all behind :class:`stereovs.control.base.ControlLaw`.

Use :func:`stereovs.control.registry.get` to build a law by name, and
:func:`stereovs.control.registry.names` for the list.
"""
