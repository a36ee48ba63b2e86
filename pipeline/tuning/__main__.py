"""``python -m scorpio.pipeline.tuning {pid,anc,lqr}``: run the tuning procedure."""

import sys

from scorpio.pipeline.tuning.procedure import main

sys.exit(main())
