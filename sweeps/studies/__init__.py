"""Parameter studies run by `reachset sweep`: 1-DOF joints and n-DOF braking.

`STUDIES` maps a study kind (``sweep.kind`` of a config) to the class that implements it, as
"module:Class" so that a study module is imported only when it is used. Adding a study is one
entry here (the protocol: `sweeps.engine.runner`); the engine itself never names a study.
"""

from importlib import import_module

STUDIES: dict[str, str] = {
    "joint": "sweeps.studies.joint:JointStudy",
    "braking": "sweeps.studies.braking:BrakingStudy",
}


def load(kind: str):
    """A fresh study object of `kind` (one of `STUDIES`)."""
    module, _, name = STUDIES[kind].partition(":")
    return getattr(import_module(module), name)()
