"""OHSN: optimal-horizon social navigation (library side: pure, no transport)."""

__version__ = "0.1.0"
