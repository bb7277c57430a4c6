"""The desktop app (``softbody gui``): a PySide6 window around the core and the renderer.

``session`` and ``energy_history`` are Qt-free (the controller, unit-testable without a
display); the other modules are widgets that only bind to a ``Session``.
"""
import os

# pyvistaqt picks its Qt binding from QT_API when first imported: we ship PySide6 only.
os.environ.setdefault("QT_API", "pyside6")
