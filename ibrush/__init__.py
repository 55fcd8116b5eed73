"""ibrush: Illumination Brush re-created (PRT engine + Mitsuba 3 reference)."""
__version__ = "0.1.0"
