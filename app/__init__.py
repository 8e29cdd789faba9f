"""The FastAPI labeling server."""
