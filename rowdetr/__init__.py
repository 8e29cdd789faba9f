"""RowDetr: crop-row detection with polynomial rows."""

__version__ = "0.1.0"
