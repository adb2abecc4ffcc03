"""The persistent XLA compilation cache, kept outside any checkout."""

import os

DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "codesharp", "jax")


def enable_persistent_cache(path: str = DEFAULT_DIR) -> None:
    """Cache compiled XLA programs under ``path`` across processes (trusted code only)."""
    import jax

    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
