"""JAX's persistent compilation cache: where camfit keeps compiled programs between processes.

The command line turns it on by default, so a second run of any command compiles nothing: in
``$CAMFIT_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/camfit/jax`` (``~/.cache/camfit/jax``).
``CAMFIT_NO_CACHE=1`` or ``camfit --no-cache …`` turns it off; ``camfit --cache-dir DIR …`` moves it.
Library users opt in by calling ``enable_persistent_cache()`` themselves.
"""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$CAMFIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/camfit/jax``, else ``~/.cache/camfit/jax``."""
    env = os.environ.get("CAMFIT_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "camfit" / "jax"


def enable_persistent_cache(cache_dir=None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``cache_dir`` (default ``default_cache_dir()``).

    Every program is cached, however quick its compilation (JAX's default skips those under 1 s, which
    are most of camfit's). Returns the folder, or None when it cannot be created (the cache then stays off).
    """
    import jax

    path = Path(cache_dir).expanduser() if cache_dir else default_cache_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
