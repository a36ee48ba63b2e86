"""``python -m scorpio.pipeline`` runs the ``scorpio`` command line."""

import sys

try:
    from scorpio.pipeline.cli import main
except KeyboardInterrupt:  # Ctrl-C while the command line is still being imported
    print("interrupted", file=sys.stderr)
    sys.exit(130)

main()
