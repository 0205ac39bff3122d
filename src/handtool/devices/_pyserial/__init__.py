"""pyserial URL handlers of handtool (``handtool://<emulator>``).

:mod:`handtool.devices._emulation` appends this package to
``serial.protocol_handler_packages`` so that pyserial finds
:mod:`.protocol_handtool` for ``handtool://`` URLs.
"""

__all__: list[str] = []
