"""JAX's persistent compilation cache for the `gp3` commands.

Compiling the search and the networks dominates a short run on CPU: most of `gp3 plan`'s first plan is compiling.
With the cache on, a later process that compiles the same programs reads them from disk instead (what that saves:
docs/cli.md, "Compiled programs on disk"), and worker processes started after `enable()` use the same folder.

The `gp3` command turns it on at start. Python users call `enable()` themselves, before their first jit call: JAX
reads the setting when it first compiles.

    GP3_COMPILE_CACHE=DIR    cache in DIR (default: $XDG_CACHE_HOME/gp3jax/xla, else ~/.cache/gp3jax/xla)
    GP3_COMPILE_CACHE=off    no cache (also "0", "none" or empty)

MuJoCo Warp's kernel cache goes beside it (`~/.cache/gp3jax/warp` by default, through WARP_CACHE_PATH), so that
a second MJX Warp run on the machine skips the minutes of kernel builds of its first.

A cache folder that JAX_COMPILATION_CACHE_DIR or jax.config already names is kept as it is.
"""

from __future__ import annotations

import os
import warnings

ENV = "GP3_COMPILE_CACHE"
WARP_ENV = "WARP_CACHE_PATH"
"""Warp's own setting of its kernel cache folder: `enable` puts it beside the XLA cache (`<dir>/../warp`)."""
OFF = ("", "0", "off", "none", "false")


def default_dir() -> str:
    """$XDG_CACHE_HOME/gp3jax/xla, else ~/.cache/gp3jax/xla."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "gp3jax", "xla")


def resolve(path: str | os.PathLike | None = None) -> str | None:
    """The folder `enable(path)` would use: `path`, else $GP3_COMPILE_CACHE, else `default_dir()`; None when off."""
    if path is None:
        path = os.environ.get(ENV)
        if path is None:
            return default_dir()
    path = os.fspath(path)
    if path.strip().lower() in OFF:
        return None
    return os.path.abspath(os.path.expanduser(path))


def enable(path: str | os.PathLike | None = None) -> str | None:
    """Cache compiled programs in a folder on disk (see the module docstring) -> the folder, or None when off.

    Every compilation is cached, however quick: the search compiles dozens of small programs besides the large
    ones, and skipping them all is most of what the cache saves. The setting is also put in the environment, so
    that worker processes started afterwards use the same folder. A folder that cannot be made is a warning, not an
    error: the run goes on without the cache."""
    import jax  # on use only: the CLI imports this module before it parses its arguments

    given = os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir
    if given and path is None:
        return given
    folder = resolve(path)
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        warnings.warn(f"compilation cache off: cannot make {folder} ({e.strerror}); set {ENV}=off to silence this",
                      stacklevel=2)
        return None
    settings = {"jax_compilation_cache_dir": folder, "jax_persistent_cache_min_compile_time_secs": 0,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    for name, value in settings.items():
        jax.config.update(name, value)
        os.environ[name.upper()] = str(value)
    # MuJoCo Warp's kernels (built by NVRTC on a machine's first MJX Warp run, minutes) beside XLA's programs,
    # so that one folder holds everything a second run reads instead of compiling; a set WARP_CACHE_PATH wins.
    os.environ.setdefault(WARP_ENV, os.path.join(os.path.dirname(folder), "warp"))
    return folder
