"""The suite's two tiers: the default suite (`python -m pytest`, at most 5 minutes on 2 cores)
and the slow suite (`python -m pytest -m slow`, every case).

The default suite keeps, per claim, the cases that exercise each structure once (one joint per
reaching/braking case, one LP per solver structure, the cheap edges); the other cases of the
same check run in the slow suite. `tiered` marks them: the same test, the same reference, more
parameter values.
"""

import pytest

slow = pytest.mark.slow


def tiered(values, default):
    """`values` (parametrize values: scalars, tuples for several argnames, or a dict's keys) as
    pytest params, every one not in `default` marked slow. Ids are pytest's own."""
    default = list(default)
    missing = [d for d in default if d not in list(values)]
    if missing:
        raise ValueError(f"default cases {missing} are not among the values")
    return [
        v if v in default else pytest.param(*(v if isinstance(v, tuple) else (v,)), marks=slow)
        for v in values
    ]


class Lazy(dict):
    """A dict whose missing keys are computed by `make(key)` when a test first asks for them:
    a module fixture of per-case results computes only the cases of the tier that runs."""

    def __init__(self, make):
        super().__init__()
        self.make = make

    def __missing__(self, key):
        self[key] = value = self.make(key)
        return value
