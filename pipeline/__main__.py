"""``python -m scorpio.pipeline`` runs the ``scorpio`` command line."""

from scorpio.pipeline.cli.entry import main

main()
