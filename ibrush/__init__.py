"""ibrush: Illumination Brush re-created (PRT engine + Mitsuba 3 reference)."""
__version__ = "0.1.0"

from .alloc import configure_numpy_hugepages as _configure_numpy_hugepages

_configure_numpy_hugepages()
