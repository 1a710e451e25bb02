"""What the paper reports (Akgun & Thomaz, Sec. V), for setting our numbers beside it."""

from __future__ import annotations

from typing import Any

__all__ = ["PAPER", "RUNS"]

#: What the paper reports, for the report's side-by-side table.
PAPER: dict[str, Any] = {
    "fig7": {
        "initial_bad": 0.40,
        "initial_good": 1.00,
        "claim": "all variants from the 40% model reach >= 80% within 10 episodes; good stays 100%",
    },
    "fig8": {
        "initial": 0.0,
        "pour_episodes_to_success": {"adaptive": 3, "non-adaptive": 4},
        "claim": "both skills from 0% to a successful model; adaptive faster",
    },
    "recognition": {"close-box": 0.93, "pour": 0.91},
}

_FIG7, _FIG8 = PAPER["fig7"], PAPER["fig8"]

#: What the paper reports beside one run, by skill and then by the kind of its initial
#: demonstrations (``"*"``: any kind): ``(what, value)`` rows. A value is a rate (a float, shown
#: as a percentage), a text, a count, or one of these by the run's variant (``{"adaptive": ...,
#: "non-adaptive": ...}``, which ``{variant}`` in ``what`` names). The report adds the goal
#: model's recognition accuracy (``PAPER["recognition"]``) to every skill's rows.
RUNS: dict[str, dict[str, tuple[tuple[str, Any], ...]]] = {
    "close-box": {
        "good": (
            ("initial success (good model, Fig. 7)", _FIG7["initial_good"]),
            ("outcome (Fig. 7)", _FIG7["claim"]),
        ),
        "bad": (
            ("initial success (bad model, Fig. 7)", _FIG7["initial_bad"]),
            ("outcome (Fig. 7)", _FIG7["claim"]),
        ),
        "bad-robot": (
            ("initial success (robot, bad model, Fig. 8)", _FIG8["initial"]),
            ("outcome (Fig. 8)", _FIG8["claim"]),
        ),
    },
    "pour": {
        "*": (
            ("initial success (bad model, Fig. 8)", _FIG8["initial"]),
            (
                "episodes to a successful model ({variant}, Fig. 8)",
                _FIG8["pour_episodes_to_success"],
            ),
        ),
    },
}
