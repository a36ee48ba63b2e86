"""Where the workplace's shared data (the real recorded CAN log) lives.

The repository's checkout has ``shared/`` beside it (``<checkout>/../shared``), in
development and in CI; ``SCORPIO_SHARED`` overrides. A missing folder fails the tests
that need it: the real log is part of what the project must take.
"""

import os
from pathlib import Path

SHARED = Path(os.environ.get("SCORPIO_SHARED",
                             Path(__file__).resolve().parents[2] / "shared"))
REAL = SHARED / "data" / "real"
