"""The batching layer's traced programs on disk: `reachset._programs` (the one place for the
whole package: `sweeps.engine.batching` uses `program`, reachset's own programs `jit`)."""

from reachset._programs import (  # noqa: F401
    FORMAT,
    OURS,
    Program,
    Unkeyable,
    export,
    fingerprint,
    jit,
    key,
    load,
    program,
    save,
    source_digest,
)
