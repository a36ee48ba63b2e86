"""``python -m scorpio.pipeline`` runs the ``scorpio`` command line."""

from scorpio.pipeline.entry import main

main()
