"""When a tuning study has converged: the five criteria of ``scorpio tune``, checked by code.

A study is compared with another only once both have *converged* — equal budgets are not
enough (a search that stopped early understates its side). ``study.json`` carries the
report of this module under the key ``convergence``::

    "convergence": {
        "converged": true,                  # every criterion met
        "evaluations": 1840,                # closed-loop evaluations the study used
        "criteria": {                       # one entry per criterion, in this order
            "hypervolume":  {"met": true, "value": 0.004, "limit": 0.01, "detail": "..."},
            "refinement":   {...},
            "neighbours":   {...},
            "box_edges":    {...},
            "seeds":        {...}           # met: None until the second seed is compared
        },
        "reference_point": [40.0, 2.0],     # (effort A, rejection rad) of the hypervolume
        "hypervolume_history": [[n_evaluations, hv], ...],
        "boxes": [{"evaluations": 0, "space": {...}}, ...]   # every widening of the box
    }

A ``study.json`` without that key (a study run before the criteria existed) has not
converged: :func:`load_convergence` says so, and a claim that rests on it is *undecided*.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from scorpio.data import data_path
from scorpio.errors import ConfigError

#: The criteria, in the order ``scorpio tune`` checks and prints them.
CRITERIA = ("hypervolume", "refinement", "neighbours", "box_edges", "seeds")


def load_convergence(study: str | Path) -> dict[str, Any]:
    """The convergence report of a study: a committed study's name (``anc``, read from
    ``data/tuning/NAME/study.json``) or a study directory.

    Returns the ``convergence`` block of ``study.json`` (schema in the module docstring);
    for a study without one, ``{"converged": False, "reason": ..., "criteria": {}}``.
    A missing or unreadable ``study.json`` is a one-line ConfigError naming the file.
    """
    p = Path(study)
    d = p if (p.is_dir() or p.suffix) else data_path("tuning", str(study))
    f = d / "study.json" if d.name != "study.json" else d
    try:
        info = json.loads(f.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{f}: not found (not a `scorpio tune` study)") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(f"{f}: unreadable study ({type(exc).__name__})") from None
    conv = info.get("convergence") if isinstance(info, dict) else None
    if not isinstance(conv, dict) or not isinstance(conv.get("converged"), bool):
        return {"converged": False, "criteria": {},
                "evaluations": int(info.get("n_trials", 0)) if isinstance(info, dict) else 0,
                "reason": "no convergence report (a fixed-budget study, run before the "
                          "convergence criteria)"}
    return conv
