"""The compilation-cache policy of reachset, nbody and sweeps: on by default, in a user folder.

Importing any of the three packages calls `apply()`: JAX's persistent compilation cache is
turned on (unless the user configured one already), so a program compiled by one process is
loaded, not compiled, by the next one. Everything the cache holds is under one folder:

- ``REACHSET_CACHE_DIR`` if set, else the user cache folder of the platform
  (``platformdirs.user_cache_dir("reachset")``: ``$XDG_CACHE_HOME/reachset`` or
  ``~/.cache/reachset`` on Linux);
- ``<folder>/jax``: JAX's executables (``jax_compilation_cache_dir``);
- ``<folder>/programs``: the traced programs of the batching layer and of reachset's own
  programs (``reachset._programs``), each with its compiled executable, so that a second
  process skips tracing and lowering too (``<dir>/reachset-programs`` when JAX's cache
  folder ``<dir>`` was configured by the user).

Turn it off with ``REACHSET_CACHE=0`` (before the import) or ``reachset --no-cache`` /
`disable()` (before the first compile). A cache changes no result: a cached program is the one
that would be compiled (tested bit for bit). A ``JAX_COMPILATION_CACHE_DIR`` (or
``jax_compilation_cache_dir`` set before the import) is left as it is.
"""

import os
from pathlib import Path

import jax

ENV = "REACHSET_CACHE"
ENV_DIR = "REACHSET_CACHE_DIR"
_ON = {"", "1", "true", "yes", "on"}
_OFF = {"0", "false", "no", "off"}
_state = {"disabled": False}


def wanted() -> bool:
    """Whether the policy asks for the cache: ``REACHSET_CACHE`` unset or 1/true/yes/on."""
    value = os.environ.get(ENV, "").strip().lower()
    if value in _ON:
        return True
    if value in _OFF:
        return False
    raise ValueError(f"{ENV} must be 1 (cache on, the default) or 0 (off), got {os.environ[ENV]!r}")


def folder() -> Path:
    """The cache folder: ``REACHSET_CACHE_DIR``, else the platform's user cache folder."""
    given = os.environ.get(ENV_DIR, "").strip()
    if given:
        return Path(given).expanduser()
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("reachset", appauthor=False))


def enabled() -> bool:
    """Whether compiled programs are cached on disk in this process now."""
    if _state["disabled"] or not jax.config.jax_enable_compilation_cache:
        return False
    try:
        return wanted()
    except ValueError:
        return False


def programs_folder() -> Path | None:
    """Where the batching layer keeps its traced programs, or None when the cache is off:
    ``<folder>/programs``, or ``<dir>/reachset-programs`` beside a JAX cache folder ``<dir>``
    that was configured outside this policy (so that everything stays where the user put it)."""
    if not enabled():
        return None
    jax_dir = jax.config.jax_compilation_cache_dir
    if jax_dir and Path(jax_dir) != folder() / "jax":
        return Path(jax_dir) / "reachset-programs"
    return folder() / "programs"


def apply() -> None:
    """Turn JAX's persistent cache on in ``<folder>/jax`` unless ``REACHSET_CACHE=0`` or a cache
    folder is configured already; every executable is cached, however short its compile.
    Never raises: an invalid ``REACHSET_CACHE`` leaves the cache off (the CLI refuses it with
    one line, `wanted()` raises)."""
    try:
        if not wanted():
            return
    except ValueError:
        return
    if jax.config.jax_compilation_cache_dir is None:
        jax.config.update("jax_compilation_cache_dir", str(folder() / "jax"))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    if "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES" not in os.environ:
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


def disable() -> None:
    """Turn both caches off for this process (before its first compile: JAX opens its cache
    once, at the first compile)."""
    _state["disabled"] = True
    jax.config.update("jax_enable_compilation_cache", False)
