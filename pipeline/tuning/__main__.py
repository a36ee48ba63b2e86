"""``python -m scorpio.pipeline.tuning CONTROLLER --budget N --seed S --out DIR``: the
same procedure as ``scorpio tune`` (the command line's ``tune`` command)."""

import sys

from scorpio.pipeline.cli.entry import main

sys.exit(main(["tune", *sys.argv[1:]]))
