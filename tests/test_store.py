"""The program store (sim/store.py): traced programs kept on disk, loaded by later processes."""

import os
import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from blfdsc_jax.sim import store


class Pair(NamedTuple):
    a: jax.Array
    b: jax.Array


def toy(c: Pair, k):
    """A small function with a pytree in and out, a loop and a transcendental (compiles in ms)."""
    def body(i, c):
        return Pair(c.a * jnp.cos(k) + jnp.sin(c.b), c.b + 0.1 * c.a)

    c = jax.lax.fori_loop(0, 5, body, c)
    return {"c": c, "norm": jnp.sqrt(c.a ** 2 + c.b ** 2)}


def _never():
    raise AssertionError("a stored program must not be traced again")


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(store, "directory", lambda: str(tmp_path / "programs"))
    return tmp_path / "programs"


def test_a_stored_program_is_loaded_without_tracing_and_gives_the_same_bits(folder):
    c = Pair(jnp.linspace(0.0, 1.0, 4), jnp.linspace(-1.0, 2.0, 4))
    want = jax.jit(toy)(c, jnp.asarray(0.3))
    first = store.StoredFunction(lambda: toy, "toy", "v=1")
    got = first(c, jnp.asarray(0.3))
    assert len(os.listdir(folder)) == 1
    again = store.StoredFunction(_never, "toy", "v=1")  # as a new process would: make() is never called
    for res in (got, again(c, jnp.asarray(0.3))):
        assert jax.tree_util.tree_structure(res) == jax.tree_util.tree_structure(want)
        for x, y in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_entries_are_keyed_by_shapes_and_static_settings(folder):
    f = store.StoredFunction(lambda: toy, "toy", "v=1")
    f(Pair(jnp.zeros(4), jnp.ones(4)), jnp.asarray(0.3))
    f(Pair(jnp.zeros(8), jnp.ones(8)), jnp.asarray(0.3))  # another lane count
    store.StoredFunction(lambda: toy, "toy", "v=2")(Pair(jnp.zeros(4), jnp.ones(4)), jnp.asarray(0.3))
    assert len(os.listdir(folder)) == 3


def test_a_damaged_entry_is_replaced(folder):
    c, k = Pair(jnp.arange(3.0), jnp.ones(3)), jnp.asarray(1.1)
    want = store.StoredFunction(lambda: toy, "toy", "v=1")(c, k)
    (path,) = folder.iterdir()
    path.write_bytes(path.read_bytes()[:100])  # a truncated write of another process
    got = store.StoredFunction(lambda: toy, "toy", "v=1")(c, k)
    np.testing.assert_array_equal(np.asarray(got["norm"]), np.asarray(want["norm"]))
    assert store.StoredFunction(_never, "toy", "v=1")(c, k)["norm"].shape == (3,)  # rewritten whole


def test_the_store_is_bounded(folder, monkeypatch):
    monkeypatch.setattr(store, "MAX_ENTRIES", 2)
    f = store.StoredFunction(lambda: toy, "toy", "v=1")
    for n in (1, 2, 3, 4):
        f(Pair(jnp.zeros(n), jnp.ones(n)), jnp.asarray(0.3))
    assert len([p for p in os.listdir(folder) if p.endswith(".jaxprog")]) == 2


def test_donated_arguments_are_donated(folder):
    f = store.StoredFunction(lambda: toy, "toy", "v=1", donate=(0,))
    c = Pair(jnp.zeros(4), jnp.ones(4))
    f(c, jnp.asarray(0.3))
    assert c.a.is_deleted() and c.b.is_deleted()


def test_user_references_are_not_stored():
    from blfdsc_jax.model.references import get_reference
    from blfdsc_jax.sim.config import make_config

    assert store.program_key(make_config(horizon=1.0).program) is not None
    custom = make_config(horizon=1.0, reference=lambda t: jnp.stack([t, 0 * t, 0 * t])).program
    assert store.program_key(custom) is None
    assert store.reference_key(get_reference("helix")) == "helix"


def test_no_cache_turns_the_store_off(tmp_path):
    """BLFDSC_NO_CACHE=1 turns off the compilation cache, even with JAX_COMPILATION_CACHE_DIR set
    (JAX reads that variable itself), and the store with it."""
    code = ("import blfdsc_jax, jax; from blfdsc_jax.sim import store; "
            "print(blfdsc_jax.COMPILATION_CACHE, store.directory(), jax.config.jax_enable_compilation_cache)")
    env = dict(os.environ, BLFDSC_NO_CACHE="1", JAX_COMPILATION_CACHE_DIR=str(tmp_path / "c"))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    assert out.split() == ["None", "None", "False"]


def test_a_program_export_refuses_runs_as_a_plain_jit_unstored(folder):
    """A host callback cannot be serialized: the function still runs (plain jit), nothing is written."""
    def with_callback(c: Pair, k):
        twice = jax.pure_callback(lambda a: np.asarray(a) * 2.0, jax.ShapeDtypeStruct(c.a.shape, c.a.dtype), c.a)
        return {"twice": twice, "k": k + 1.0}

    f = store.StoredFunction(lambda: with_callback, "cb", "v=1")
    for _ in range(2):
        out = f(Pair(jnp.arange(3.0), jnp.ones(3)), jnp.asarray(0.5))
        np.testing.assert_array_equal(np.asarray(out["twice"]), [0.0, 2.0, 4.0])
        assert float(out["k"]) == 1.5
    assert not folder.exists() or not os.listdir(folder)


def test_a_sharded_program_is_stored_and_loaded_per_mesh(folder):
    """A shard_map program over the two host devices: stored with its arguments' partitions, loaded
    by a new instance without tracing, bit-identical to jax.jit, its outputs split over the devices
    as the jit's; the same program on another mesh shape or partition is another entry."""
    from jax.sharding import NamedSharding, PartitionSpec as PS

    from blfdsc_jax.sim.devices import mesh

    m = mesh(jax.devices()[:2])
    lanes = NamedSharding(m, PS("lanes"))
    sharded = jax.shard_map(jax.vmap(toy, in_axes=(0, None)), mesh=m, in_specs=(PS("lanes"), PS()), out_specs=PS("lanes"))
    c = jax.device_put(Pair(jnp.linspace(0.0, 1.0, 8), jnp.linspace(-1.0, 2.0, 8)), lanes)
    k = jnp.asarray(0.3)
    want = jax.jit(sharded)(c, k)
    got = store.StoredFunction(lambda: sharded, "toy", "v=1", mesh=m)(c, k)
    again = store.StoredFunction(_never, "toy", "v=1", mesh=m)(c, k)
    assert len(os.listdir(folder)) == 1
    for res in (got, again):
        for x, y in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(want)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
            assert x.sharding.is_equivalent_to(y.sharding, x.ndim)
    store.StoredFunction(lambda: toy, "toy", "v=1")(Pair(jnp.zeros(8), jnp.ones(8)), k)  # one device: another entry
    assert len(os.listdir(folder)) == 2
    unplaced = Pair(jnp.linspace(0.0, 1.0, 8), jnp.linspace(-1.0, 2.0, 8))  # replicated: another partition
    res = store.StoredFunction(lambda: sharded, "toy", "v=1", mesh=m)(unplaced, k)
    assert len(os.listdir(folder)) == 3
    for x, y in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(want)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


HOLD = """
import sys, time, filelock
lock = filelock.FileLock(sys.argv[1])
lock.acquire()
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def _holder(lock_path, seconds):
    """Another process holding the compile lock ``lock_path`` for ``seconds`` (released at its exit)."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(lock_path), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _compiles(fn):
    """XLA compiles (or cache loads) that ``fn()`` causes, counted by JAX's duration event."""
    events = []

    def on(event, duration, **_):
        if event == "/jax/core/compile/backend_compile_duration":
            events.append(duration)

    jax.monitoring.register_event_duration_secs_listener(on)
    try:
        fn()
    finally:
        jax.monitoring.unregister_event_duration_listener(on)
    return len(events)


def test_a_program_is_compiled_holding_its_lock_and_the_call_compiles_nothing_more(folder):
    """The first call compiles under the entry's lock (free again afterwards), and the call that
    follows runs that executable: one compile in all, as a plain jit's first call."""
    import filelock

    f = store.StoredFunction(lambda: toy, "toy", "v=lock")
    c, k = Pair(jnp.linspace(0.0, 1.0, 5), jnp.ones(5)), jnp.asarray(0.7)
    assert _compiles(lambda: f(c, k)) == 1
    (entry,) = folder.iterdir()
    lock = store._lock_path(str(entry))
    assert os.path.exists(lock) and os.path.dirname(lock) == str(folder.parent / "program-locks")
    filelock.FileLock(lock).acquire(timeout=0)  # released by the compile
    assert _compiles(lambda: f(c, k)) == 0


def test_a_process_waits_for_another_compiling_the_same_program(folder, monkeypatch):
    """Another process holds the program's compile lock: this one says it waits (cache.waiting,
    which the CLI's compile notice listens to) and compiles only once the lock is released; a
    holder that never lets go is waited for COMPILE_WAIT_S at most, then the call compiles anyway."""
    import time

    from blfdsc_jax import cache

    told = []
    monkeypatch.setattr(cache, "_WAIT_LISTENERS", [lambda: told.append(time.perf_counter())])
    c, k = Pair(jnp.linspace(0.0, 1.0, 6), jnp.ones(6)), jnp.asarray(0.2)
    f = store.StoredFunction(lambda: toy, "toy", "v=wait")
    path = os.path.join(str(folder), f"toy-{f._key(*_tree_avals((c, k)))}.jaxprog")
    holder = _holder(store._lock_path(path), 1.5)
    t0 = time.perf_counter()
    got = f(c, k)
    waited = time.perf_counter() - t0
    holder.wait(timeout=30)
    assert len(told) == 1 and waited >= 1.0, waited  # the holder slept 1.5 s after saying "held"
    np.testing.assert_array_equal(np.asarray(got["norm"]), np.asarray(jax.jit(toy)(c, k)["norm"]))

    monkeypatch.setattr(store, "COMPILE_WAIT_S", 0.3)
    g = store.StoredFunction(lambda: toy, "toy", "v=stuck")
    path = os.path.join(str(folder), f"toy-{g._key(*_tree_avals((c, k)))}.jaxprog")
    holder = _holder(store._lock_path(path), 60)
    try:
        t0 = time.perf_counter()
        assert g(c, k)["norm"].shape == (6,)  # compiled without the lock after 0.3 s
        assert time.perf_counter() - t0 < 30 and len(told) == 2
    finally:
        holder.kill()
        holder.wait()


def _tree_avals(args):
    leaves, tree = jax.tree_util.tree_flatten(args)
    return tree, tuple(store._aval(x) for x in leaves)
