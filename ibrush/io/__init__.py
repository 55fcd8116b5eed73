"""File formats: HDR images (EXR, Radiance HDR), PNG, Mitsuba scene export."""
