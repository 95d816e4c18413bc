"""The batching layer's traced programs on disk: `reachset._programs` (the one place for the
whole package: `sweeps.engine.batching` uses `traced`, `export_later` and `load`, reachset's
own programs `jit`)."""

from reachset._programs import (  # noqa: F401
    FORMAT,
    OURS,
    Program,
    Unkeyable,
    compile_kept,
    compile_relocated,
    executable_name,
    export,
    export_later,
    fingerprint,
    gc_paused,
    in_background,
    jit,
    key,
    load,
    load_executable,
    program,
    save,
    source_digest,
    traced,
    wait_for_loads,
)
