"""The settings every JAX process of ours starts with: the persistent XLA compilation
cache (kept outside any checkout) and XLA's CPU threading."""

import contextlib
import dataclasses
import os
from dataclasses import dataclass

from codesharp.executables import enable_store

DEFAULT_DIR = os.path.join(os.path.expanduser("~"), ".cache", "codesharp", "jax")

# XLA's CPU operations without Eigen's intra-op thread pool. Measured with the demo preset's
# training update on 2 cores: one process 1,840 -> 2,463 env steps/s, two processes at once
# (learner and evaluator) 2,316 -> 3,038 together; Eigen's pool threads mostly spin.
CPU_THREADING_FLAGS = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")


def single_threaded_cpu_ops(environ=os.environ) -> None:
    """Add :data:`CPU_THREADING_FLAGS` to ``XLA_FLAGS`` (each unless it is set there
    already, so a user's own choice stands). XLA reads them when this process first
    uses a backend; child processes inherit them."""
    flags = environ.get("XLA_FLAGS", "").split()
    for flag in CPU_THREADING_FLAGS:
        name = flag.lstrip("-").split("=")[0]
        if not any(f.lstrip("-").split("=")[0] == name for f in flags):
            flags.append(flag)
    environ["XLA_FLAGS"] = " ".join(flags)


STORE_SWITCH = "CODESHARP_EXECUTABLE_STORE"  # "off": programs are traced and found in the XLA cache only


def enable_persistent_cache(path: str = DEFAULT_DIR) -> None:
    """Cache compiled XLA programs under ``path`` across processes (trusted code only),
    with :func:`single_threaded_cpu_ops` (the flags are part of the cache key), and the
    store of serialized executables (:mod:`codesharp.executables`) unless the environment
    sets ``CODESHARP_EXECUTABLE_STORE=off``."""
    single_threaded_cpu_ops()
    import jax

    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    # Every program, the eager operations' tiny ones too: on 2 busy cores each of those takes
    # 0.2-0.5 s to compile (a warm e2e run's learner and evaluator compiled 208 of them, 15.7 s)
    # and milliseconds to load.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    if os.environ.get(STORE_SWITCH, "on").lower() != "off":
        enable_store()


@contextlib.contextmanager
def compilation_cache_off():
    """XLA compiles in this block without the persistent compilation cache (neither read
    nor written). JAX decides once per process whether it uses the cache, so the flag alone
    does not do it: the decision is reset on the way in and out."""
    import jax
    from jax.experimental.compilation_cache import compilation_cache

    was_on = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", was_on)
        compilation_cache.reset_cache()


def add_compile_cache_option(parser) -> None:
    """``--compile-cache`` for a benchmark that times compilation (``args.compile_cache``)."""
    parser.add_argument(
        "--compile-cache",
        action="store_true",
        help="compile the timed programs through the persistent compilation cache: compile "
        "times then measure what a warm run pays (tracing, lowering, a cache load); by "
        "default they are compiled afresh",
    )


@dataclass(frozen=True)
class Compilation:
    """One XLA compilation of a process: the program's name, its wall seconds, whether the
    persistent cache served it and whether it was loaded from the executable store (a hit
    that skipped tracing). :meth:`CompileLog.drain`'s ``(small)`` entry sums ``count`` quick
    ones, ``cache_hits`` of them served by the cache."""

    program: str
    seconds: float
    cache_hit: bool
    stored_executable: bool
    count: int = 1
    cache_hits: int = 0

    def event(self) -> dict:
        """The compilation as a JSON progress event's fields."""
        return dataclasses.asdict(self)


SMALL_PROGRAMS = "(small)"


class CompileLog:
    """Every XLA compilation of this process (program name, wall seconds, whether the
    persistent cache served it), from JAX's monitoring events, and every program loaded
    from the executable store instead (``stored_executable``, a cache hit that skipped
    tracing); :meth:`drain` hands over the ones recorded since the last call."""

    _instance: "CompileLog | None" = None

    def __init__(self):
        import threading

        from jax import monitoring

        self._lock = threading.Lock()
        self._events: list[Compilation] = []
        self._hit = threading.local()
        monitoring.register_event_listener(self._on_event)
        monitoring.register_event_duration_secs_listener(self._on_duration)

    @classmethod
    def watch(cls) -> "CompileLog":
        """The process's log (listening from the first call on)."""
        if cls._instance is None:
            cls._instance = cls()
        return cls._instance

    def _on_event(self, event: str, **_kwargs) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            self._hit.value = True

    def _on_duration(self, event: str, duration: float, **kwargs) -> None:
        if event != "/jax/core/compile/backend_compile_duration":
            return
        hit, self._hit.value = getattr(self._hit, "value", False), False
        self._append(str(kwargs.get("fun_name", "?")), duration, hit, stored=False)

    def _append(self, program: str, seconds: float, hit: bool, stored: bool) -> None:
        with self._lock:
            self._events.append(Compilation(program, round(seconds, 3), hit, stored, cache_hits=int(hit)))

    @classmethod
    def record_stored(cls, program: str, seconds: float) -> None:
        """A program loaded from the executable store (recorded once a log is watching)."""
        if cls._instance is not None:
            cls._instance._append(program, seconds, hit=True, stored=True)

    SMALL_S = 0.2

    def drain(self) -> list[Compilation]:
        """Compilations since the last call: each of at least ``SMALL_S`` seconds and each
        program from the executable store, then one :data:`SMALL_PROGRAMS` entry summing the
        rest (the eager operations' tiny programs)."""
        with self._lock:
            events, self._events = self._events, []
        large = [e for e in events if e.seconds >= self.SMALL_S or e.stored_executable]
        small = [e for e in events if e.seconds < self.SMALL_S and not e.stored_executable]
        if small:
            seconds = round(sum(e.seconds for e in small), 3)
            hits = sum(e.cache_hit for e in small)
            large.append(Compilation(SMALL_PROGRAMS, seconds, False, False, count=len(small), cache_hits=hits))
        return large
