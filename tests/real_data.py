"""The real recorded CAN log the tests read (``tests/data/real/``, MIT licence, see its README)."""

from pathlib import Path

REAL = Path(__file__).resolve().parent / "data" / "real"
