"""The executable store: a program compiled in one process is loaded by the next without
tracing, gives the same results, and a damaged file is compiled again instead."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from codesharp import executables
from codesharp.executables import ExecutableStore, package_source_digest
from codesharp.jax_cache import Compilation, CompileLog
from codesharp_learner.programs import _Compiled

TRACES = []


def program():
    """A new function object each time, as in a new process (JAX keeps traces per function)."""

    def scaled_cumsum(x, scale):
        TRACES.append(x.shape)  # runs only while JAX traces
        return jnp.cumsum(x) * scale, (x * 2).sum()

    return scaled_cumsum


@pytest.fixture
def store(tmp_path, monkeypatch):
    store = ExecutableStore(tmp_path / "executables")
    monkeypatch.setattr(executables, "_active", store)
    return store


def stored_files(store):
    return sorted(store.path.glob("*.exe"))


def test_a_second_program_of_the_same_identity_loads_without_tracing(store):
    log = CompileLog.watch()
    log.drain()
    x, scale = jnp.arange(6.0), jnp.float32(3.0)
    TRACES.clear()
    first = _Compiled(program(), identity="demo-v1")(x, scale)
    assert TRACES == [(6,)] and len(stored_files(store)) == 1
    log.drain()

    again = _Compiled(program(), identity="demo-v1")(x, scale)
    assert TRACES == [(6,)]  # not traced again
    events = log.drain()
    assert [e for e in events if e.program == "jit(scaled_cumsum)"] == [
        Compilation("jit(scaled_cumsum)", events[0].seconds, cache_hit=True, stored_executable=True, cache_hits=1)
    ]
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(again), strict=True))


def test_identity_and_shapes_each_get_their_own_executable(store):
    x = jnp.arange(4.0)
    _Compiled(program(), identity="a")(x, jnp.float32(1.0))
    _Compiled(program(), identity="b")(x, jnp.float32(1.0))
    _Compiled(program(), identity="a")(jnp.arange(5.0), jnp.float32(1.0))
    _Compiled(program(), identity="a")(x, jnp.float32(1.0))  # loaded: no new file
    assert len(stored_files(store)) == 3
    assert store.key("a", "sig") != store.key("a", "sig2") != store.key("b", "sig")


def test_a_program_without_identity_is_never_stored(store):
    _Compiled(program())(jnp.arange(3.0), jnp.float32(1.0))
    assert stored_files(store) == []


@pytest.mark.parametrize("damage", [b"", b"not a pickle", "truncated"])
def test_a_damaged_file_is_removed_and_compiled_again(store, damage, caplog):
    x, scale = jnp.arange(7.0), jnp.float32(2.0)
    expected = _Compiled(program(), identity="damaged")(x, scale)
    (file,) = stored_files(store)
    file.write_bytes(file.read_bytes()[: file.stat().st_size // 2] if damage == "truncated" else damage)
    TRACES.clear()
    with caplog.at_level("WARNING", logger="codesharp.executables"):
        result = _Compiled(program(), identity="damaged")(x, scale)
    assert TRACES == [(7,)] and "could not be loaded" in caplog.text
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(result), strict=True))
    (rewritten,) = stored_files(store)
    assert store.load(rewritten.stem) is not None  # stored again, whole


def test_the_least_recently_used_files_go_beyond_the_limit(tmp_path):
    store = ExecutableStore(tmp_path, limit_bytes=10_000_000)
    compiled = jax.jit(jnp.sin).lower(jnp.arange(3.0)).compile()
    assert store.save("old", compiled) and store.save("new", compiled)
    size = (tmp_path / "new.exe").stat().st_size
    os.utime(tmp_path / "old.exe", (1, 1))
    small = ExecutableStore(tmp_path, limit_bytes=size * 5 // 2)  # room for two
    assert small.save("newest", compiled)
    assert sorted(p.stem for p in tmp_path.glob("*.exe")) == ["new", "newest"]
    with pytest.raises(ValueError, match="positive"):
        ExecutableStore(tmp_path, limit_bytes=0)


def test_the_source_digest_follows_every_file_of_the_packages(tmp_path, monkeypatch):
    package = tmp_path / "digest_probe"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "sub" / "step.py").write_text("SCALE = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    before = package_source_digest(("digest_probe",))
    (package / "sub" / "step.py").write_text("SCALE = 2\n")
    changed = package_source_digest(("digest_probe",))
    (package / "sub" / "extra.py").write_text("")
    assert len({before, changed, package_source_digest(("digest_probe",))}) == 3
    assert package_source_digest(("codesharp", "codesharp_learner")) == package_source_digest()


def test_another_process_loads_what_this_one_stored(store):
    x, scale = jnp.arange(9.0), jnp.float32(0.5)
    expected = _Compiled(program(), identity="across")(x, scale)
    child = textwrap.dedent(f"""
        import jax.numpy as jnp, numpy as np
        from codesharp import executables
        from codesharp.jax_cache import CompileLog, enable_persistent_cache
        enable_persistent_cache()
        executables.enable_store({str(store.path)!r})
        from codesharp_learner.programs import _Compiled
        import test_executables as t
        log = CompileLog.watch()
        result = _Compiled(t.program(), identity="across")(jnp.arange(9.0), jnp.float32(0.5))
        assert t.TRACES == [], t.TRACES
        assert any(e.stored_executable for e in log.drain())
        print(np.asarray(result[0]).tolist(), float(result[1]))
    """)
    done = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=300, cwd=os.path.dirname(__file__)
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split("\n")[-2] == f"{np.asarray(expected[0]).tolist()} {float(expected[1])}"


def test_the_environment_switch_turns_the_store_off():
    code = (
        "from codesharp import executables; from codesharp.jax_cache import enable_persistent_cache\n"
        "enable_persistent_cache(); print(executables.active_store() is None)"
    )
    for switch, off in (("off", "True"), ("on", "False")):
        env = {**os.environ, "CODESHARP_EXECUTABLE_STORE": switch}
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0 and done.stdout.split() == [off], done.stderr[-2000:]


def sorted_noise():
    """A program whose XLA:CPU executable, loaded by the compilation cache and serialized
    again, lacks kernels ("Function slice_bitcast_fusion.4 not found" when it runs)."""

    def noisy_sort(x, key):
        first, second = jax.random.split(key)
        ranked = jnp.sort(x * jax.random.uniform(first, x.shape))
        return jnp.cumsum(ranked) + jax.random.normal(second, x.shape), jnp.argmax(ranked)

    return noisy_sort


def test_what_the_compilation_cache_served_is_stored_from_its_entry_and_runs_in_another_process(store, monkeypatch):
    """After a change of our source the store starts empty while the compilation cache
    holds the programs: the cache's own bytes are stored, so the next process loads the
    program untraced, and it runs."""
    previous = jax.config.jax_persistent_cache_min_compile_time_secs
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    size = int(np.random.default_rng().integers(100, 10**5))  # a shape new to the compilation cache
    x, key = jnp.arange(float(size)), jax.random.PRNGKey(1)
    try:
        expected = _Compiled(sorted_noise(), identity="compiled")(x, key)
        log = CompileLog.watch()
        log.drain()
        monkeypatch.setattr(CompileLog, "SMALL_S", 0.0)  # this program's own event, however quick its load
        served = _Compiled(sorted_noise(), identity="served")(x, key)  # the same HLO: a cache hit
        assert any(e.program == "jit(noisy_sort)" and e.cache_hit for e in log.drain())
    finally:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", previous)
    assert len(stored_files(store)) == 2
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(expected), jax.tree.leaves(served), strict=True))
    child = textwrap.dedent(f"""
        import jax, jax.numpy as jnp, numpy as np
        from codesharp import executables
        from codesharp.jax_cache import CompileLog, enable_persistent_cache
        enable_persistent_cache()
        executables.enable_store({str(store.path)!r})
        from codesharp_learner.programs import _Compiled
        import test_executables as t
        log = CompileLog.watch()
        total, best = _Compiled(t.sorted_noise(), identity="served")(jnp.arange({size}.0), jax.random.PRNGKey(1))
        assert [e.stored_executable for e in log.drain() if e.program == "jit(noisy_sort)"] == [True]
        print(float(np.asarray(total).sum()), int(best))
    """)
    done = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=300, cwd=os.path.dirname(__file__)
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split("\n")[-2] == f"{float(np.asarray(expected[0]).sum())} {int(expected[1])}"


def test_quick_compiles_are_summed_and_stored_programs_listed():
    log = CompileLog.watch()
    log.drain()
    log._append("jit(add)", 0.01, hit=True, stored=False)
    log._append("jit(mul)", 0.05, hit=False, stored=False)
    log._append("jit(act)", 0.03, hit=True, stored=True)
    log._append("jit(learn)", 3.0, hit=False, stored=False)
    assert [e.program for e in log.drain()] == ["jit(act)", "jit(learn)", "(small)"]
    log._append("jit(add)", 0.01, hit=True, stored=False)
    log._append("jit(mul)", 0.05, hit=False, stored=False)
    (small,) = log.drain()
    assert small == Compilation("(small)", 0.06, cache_hit=False, stored_executable=False, count=2, cache_hits=1)


def test_an_iterations_totals_count_the_archive_program_only_when_compiled():
    from codesharp_orchestrator.phases.state import ARCHIVE_PROGRAM, CompileTotals

    totals = CompileTotals()
    totals.add(Compilation(ARCHIVE_PROGRAM, 4.25, cache_hit=False, stored_executable=False))
    totals.add(Compilation(ARCHIVE_PROGRAM, 0.5, cache_hit=True, stored_executable=True, cache_hits=1))
    totals.add(Compilation("(small)", 0.125, cache_hit=False, stored_executable=False, count=9, cache_hits=3))
    assert totals.event() == {"seconds": 4.875, "archive_programs": 1}
