"""Compiled XLA executables kept on disk, found by a key that needs no tracing.

JAX's persistent compilation cache keys a program by its lowered HLO, so a process that
needs a program another process compiled still traces and lowers it, and XLA then
re-runs shape refinement on the cached module: on the demo's archive program that is about
23 CPU-seconds per process. An :class:`ExecutableStore` keeps the serialized executable
under a key made of what defines the computation (the caller's ``identity``: program,
configuration, archive content; the argument shapes) and of everything that could change
the same description's program (the source of our packages, library versions, XLA flags,
device and CPU), so another process loads it in about 4 CPU-seconds without tracing.

A program that XLA's persistent compilation cache served is stored too, from the bytes
of the cache's entry: serialized again, such an XLA:CPU executable lacks some of its kernels
("Function ... not found" when it runs), and without it every process would trace the
programs again after a change of our source until the compilation cache is emptied.

Loading runs code from the files (pickles and machine code): like the compilation cache,
the store directory must be writable only by the user who runs codesharp.
"""

import functools
import hashlib
import importlib.metadata
import importlib.util
import io
import logging
import os
import pickle
import platform
import tempfile
import threading
from pathlib import Path

log = logging.getLogger(__name__)

DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "codesharp", "executables")
DEFAULT_LIMIT_BYTES = 4 << 30
SOURCE_PACKAGES = ("codesharp", "codesharp_learner")  # the packages whose code builds programs
LIBRARIES = ("jax", "jaxlib", "flax", "optax", "craftax", "numpy")


def package_source_digest(packages=SOURCE_PACKAGES) -> str:
    """SHA-256 over every ``.py`` file (relative path and content) of ``packages``."""
    digest = hashlib.sha256()
    for name in packages:
        spec = importlib.util.find_spec(name)
        roots = list(spec.submodule_search_locations or []) if spec else []
        digest.update(f"{name}:{len(roots)}:".encode())
        for root in map(Path, roots):
            for path in sorted(root.rglob("*.py")):
                digest.update(f"{path.relative_to(root)}:".encode())
                digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()


def _cpu_description() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            lines = [line for line in cpuinfo if line.startswith(("model name", "flags"))]
        return "".join(sorted(set(lines)))
    except OSError:
        return platform.processor() or platform.machine()


@functools.cache
def environment_digest() -> str:
    """What, besides a program's own description, decides the executable XLA builds for it
    in this process (computed once per process)."""
    import jax

    def version(library):
        try:
            return importlib.metadata.version(library)
        except importlib.metadata.PackageNotFoundError:
            return "-"

    device = jax.devices()[0]
    parts = [
        package_source_digest(),
        *(f"{lib}={version(lib)}" for lib in LIBRARIES),
        os.environ.get("XLA_FLAGS", ""),
        str(jax.config.jax_enable_x64),
        str(jax.config.jax_default_matmul_precision),
        device.platform,
        device.device_kind,
        device.client.platform_version,
        _cpu_description(),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


class ExecutableStore:
    """Serialized ``jax.stages.Compiled`` files under ``path``, the least recently used
    removed once they take more than ``limit_bytes``. A file that cannot be read or loaded
    is removed and reported as a miss, so the caller compiles again."""

    SUFFIX = ".exe"

    def __init__(self, path: str | os.PathLike = DEFAULT_DIR, limit_bytes: int = DEFAULT_LIMIT_BYTES):
        if limit_bytes <= 0:
            raise ValueError(f"limit_bytes must be positive, got {limit_bytes}")
        self.path, self.limit_bytes = Path(path), limit_bytes
        self.path.mkdir(parents=True, exist_ok=True)
        _watch_the_compilation_cache()

    def key(self, identity: str, signature: str) -> str:
        """The file key of a computation (``identity``) at an argument ``signature``."""
        return hashlib.sha256(f"{environment_digest()}\n{identity}\n{signature}".encode()).hexdigest()

    def _file(self, key: str) -> Path:
        return self.path / f"{key}{self.SUFFIX}"

    def load(self, key: str):
        """The executable stored under ``key``, or None."""
        from jax.experimental.serialize_executable import deserialize_and_load

        file = self._file(key)
        try:
            payload, in_tree, out_tree = pickle.loads(file.read_bytes())
            compiled = deserialize_and_load(payload, in_tree, out_tree)
        except FileNotFoundError:
            return None
        except Exception as error:  # a truncated, corrupt or foreign file: compile again
            log.warning(
                "stored executable %s could not be loaded (%s: %s); it is removed and compiled again",
                file,
                type(error).__name__,
                error,
            )
            file.unlink(missing_ok=True)
            return None
        os.utime(file)  # recently used
        return compiled

    def load_or_compile(self, key: str, lower):
        """(executable, loaded): the one stored under ``key``, or else ``lower().compile()``,
        stored under ``key`` (from the compilation cache's bytes when the cache served it)."""
        compiled = self.load(key)
        if compiled is not None:
            return compiled, True
        _served.by_cache, _served.entry = False, None
        compiled = lower().compile()
        if not getattr(_served, "by_cache", False):
            self.save(key, compiled)
        elif _served.entry is not None:
            self.save(key, compiled, cache_entry=_served.entry)
        return compiled, False

    def save(self, key: str, compiled, cache_entry: bytes | None = None) -> bool:
        """Store ``compiled`` under ``key`` (atomically: readers see all of it or nothing),
        with the executable's bytes from ``cache_entry`` when the compilation cache served
        it; False when this executable cannot be serialized or written."""
        from jax.experimental.serialize_executable import serialize

        temporary = None
        try:
            payload, in_tree, out_tree = serialize(compiled)  # (JAX's checks of what it can serialize)
            if cache_entry is not None:
                payload = _with_executable_bytes(compiled, cache_entry)
            blob = pickle.dumps((payload, in_tree, out_tree), protocol=pickle.HIGHEST_PROTOCOL)
            with tempfile.NamedTemporaryFile(dir=self.path, prefix=".tmp-", delete=False) as handle:
                temporary = handle.name
                handle.write(blob)
            os.replace(temporary, self._file(key))
        except (ValueError, NotImplementedError, TypeError, AttributeError, pickle.PicklingError, OSError) as error:
            # NotImplementedError: JAX cannot serialize executables with constant arguments;
            # AttributeError: a JAX whose compiled programs no longer hold what this takes
            log.warning("executable %s was not stored (%s: %s)", key[:12], type(error).__name__, error)
            if temporary is not None:
                Path(temporary).unlink(missing_ok=True)  # a full disk leaves no partial file behind
            return False
        self._prune()
        return True

    def _prune(self) -> None:
        files = []
        for file in self.path.glob(f"*{self.SUFFIX}"):
            try:
                stat = file.stat()
            except FileNotFoundError:  # another process pruned it
                continue
            files.append((stat.st_mtime, stat.st_size, file))
        total = sum(size for _, size, _ in files)
        for _, size, file in sorted(files):
            if total <= self.limit_bytes:
                break
            file.unlink(missing_ok=True)
            total -= size


def _with_executable_bytes(compiled, executable: bytes) -> bytes:
    """The payload :func:`jax.experimental.serialize_executable.serialize` makes of
    ``compiled``, with ``executable`` as its executable's bytes."""
    import jax
    from jax._src.lib import xla_client
    from jax.experimental.serialize_executable import _JaxPjrtPickler

    class CachedExecutable(_JaxPjrtPickler):
        def persistent_id(self, obj):
            if isinstance(obj, xla_client.LoadedExecutable):
                return "exec", executable
            return super().persistent_id(obj)

    args_info, _ = jax.tree_util.tree_flatten(compiled.args_info)
    with io.BytesIO() as file:
        CachedExecutable(file).dump((compiled._executable._unloaded_executable, args_info, compiled._no_kwargs))
        return file.getvalue()


_active: ExecutableStore | None = None
# by_cache: whether the persistent compilation cache served this thread's last compile; entry:
# the executable's bytes in the cache's entry it read last (None where this JAX gives no hold on them)
_served = threading.local()


def _note_cache_hit(event: str, **_kwargs) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _served.by_cache = True


def _keep_cache_entries() -> None:
    """Keep the executable's bytes of each entry the compilation cache reads (in
    :data:`_served`), by wrapping the function of JAX's cache that takes them out of the
    entry; where this JAX has no such function, served programs are not stored."""
    from jax._src import compilation_cache

    extract = getattr(compilation_cache, "extract_executable_and_time", None)
    if extract is None:
        log.info("this JAX's compilation cache gives no hold on its entries: programs it serves are not stored")
        return

    @functools.wraps(extract)
    def extract_and_keep(entry):
        executable, compile_time = extract(entry)
        _served.entry = executable
        return executable, compile_time

    compilation_cache.extract_executable_and_time = extract_and_keep


@functools.cache
def _watch_the_compilation_cache() -> None:
    from jax import monitoring

    monitoring.register_event_listener(_note_cache_hit)
    _keep_cache_entries()


def enable_store(path: str | os.PathLike = DEFAULT_DIR, limit_bytes: int = DEFAULT_LIMIT_BYTES) -> ExecutableStore:
    """Make the process's programs load from and save to a store at ``path``."""
    global _active
    _active = ExecutableStore(path, limit_bytes)
    return _active


def active_store() -> ExecutableStore | None:
    """The process's store (None until :func:`enable_store`)."""
    return _active
