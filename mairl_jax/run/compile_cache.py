"""The persistent XLA compilation cache: on by default under the user's cache directory, one flag to turn off.

A rerun of the same configuration (another seed, a resumed run, a new run dir) then loads its programs from
disk instead of compiling them (on an H100 the MAIRL chunk takes ~40 s to compile).

    --compile-cache DIR    use DIR
    --compile-cache off    no persistent cache
    (unset)                $MAIRL_COMPILE_CACHE, else $XDG_CACHE_HOME/mairl_jax/xla, else ~/.cache/mairl_jax/xla;
                           a directory JAX already has (JAX_COMPILATION_CACHE_DIR) is kept as it is
"""
from __future__ import annotations

import os
from pathlib import Path

FLAG = "--compile-cache"


def default_dir() -> Path:
    """The cache directory used when no flag is given."""
    if os.environ.get("MAIRL_COMPILE_CACHE"):
        return Path(os.environ["MAIRL_COMPILE_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mairl_jax" / "xla"


def pop_flag(argv: list[str]) -> tuple[list[str], str | None]:
    """(argv without `--compile-cache VALUE` / `--compile-cache=VALUE`, VALUE or None). ValueError if no value."""
    out, value, it = [], None, iter(argv)
    for a in it:
        if a == FLAG:
            value = next(it, None)
            if value is None or value.startswith("--"):
                raise ValueError(f"{FLAG} needs a directory or 'off'")
        elif a.startswith(FLAG + "="):
            value = a.split("=", 1)[1]
        else:
            out.append(a)
    return out, value


def enable(setting: str | None) -> str | None:
    """Turns the process's persistent cache on (setting: None = default, a directory) or leaves it off ('off').
    Returns the directory in use, or None."""
    import jax

    if setting == "off" or os.environ.get("MAIRL_COMPILE_CACHE") == "off":
        return None
    if setting is None and jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    path = Path(setting).expanduser() if setting else default_dir()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None  # an unwritable cache directory must not stop a run: it only costs compile time
    jax.config.update("jax_compilation_cache_dir", str(path))
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:  # else the user's threshold stands
        # small programs too (the default skips compiles under 1 s: most of a CPU run's evaluation programs)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return str(path)
