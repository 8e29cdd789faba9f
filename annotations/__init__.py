"""Annotation store and file formats (built on rowdetr.geometry)."""
