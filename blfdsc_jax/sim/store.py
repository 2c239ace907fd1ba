"""Traced programs kept on disk (``jax.export``), so that a new process neither traces nor lowers them.

JAX's persistent compilation cache (:mod:`blfdsc_jax.cache`) keeps compiled executables, keyed by
the lowered module: every process must still trace and lower a program before it can look it up.
For the rollout programs that is most of a warm single run (measured on the stiff scheme, one lane:
4.8 s tracing and 1 s lowering of a 9-s warm ``blfdsc simulate --scheme stiff``).  This store keeps
the lowered module itself, serialized by ``jax.export``, in ``programs/`` inside the compilation
cache's directory, one file per program and argument shapes; a later process deserializes it
(milliseconds), and the compiled executable then comes from the compilation cache as before (whose
key covers what XLA's compile depends on, ``XLA_FLAGS`` included; the lowered module does not).

A stored program is keyed by everything its trace depends on: the package's source
(:func:`blfdsc_jax.provenance.source_hash`, so any edit makes new entries), the JAX and jaxlib
versions, the backend, JAX's 64-bit mode, the program's static settings
(:class:`~blfdsc_jax.sim.config.Program`, the reference by its built-in name), the shapes and
dtypes of its arguments and, for a multi-device (``shard_map``) program, the mesh's shape and each
argument's partition over it (the module is device-agnostic: the devices are the arguments' at the
call).  Only programs of built-in references are stored (a user's reference function has no stable
identity).  The store is off whenever JAX's compilation cache
is (``BLFDSC_NO_CACHE=1``, or ``JAX_ENABLE_COMPILATION_CACHE=false``), and without the
``flatbuffers`` package (``jax.export``'s serializer).
Writes are atomic (a temporary file renamed into place), so processes may share the directory; an
unreadable entry is replaced; at most :data:`MAX_ENTRIES` are kept (the least recently used go).
Entries are pickles: the directory is trusted as the compilation cache's is (it holds executable
code either way).  A program ``jax.export`` refuses runs as a plain ``jax.jit``, unstored.

**Compiled once across processes.**  The first call of a stored program compiles it (XLA; or loads
it from the compilation cache) holding a file lock of its own (``NAME-KEY.jaxprog.lock``), so
processes that share the directory and need the same program at the same moment (two sweeps
started together, a Dask cluster's workers on a cold cache, the test suite's two workers) compile
it once: the others wait and load it from the compilation cache.  A process that dies holding the
lock releases it (an ``flock``), and a wait longer than :data:`COMPILE_WAIT_S` compiles without it;
while one waits, :func:`blfdsc_jax.cache.compile_notice` says so as it says a compile.

Calling a stored program runs the same StableHLO that ``jax.jit`` would compile for the function
(``tests/test_store.py`` checks bit-identical results), wrapped in a ``jax.jit`` of its own.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import pickle
import tempfile

import jax

MAX_ENTRIES = 64
"""Most programs kept in the store; beyond it the least recently used files are deleted."""
FORMAT = 1
"""Version of an entry's layout (part of the key)."""
COMPILE_WAIT_S = 900.0
"""Longest wait for another process compiling the same program; beyond it this one compiles too."""


@functools.lru_cache(maxsize=1)
def _source():
    from ..provenance import source_hash

    return source_hash(32)  # the code this process imported (edits after import do not change it)


def directory() -> str | None:
    """The store's directory (``programs/`` in the compilation cache's), or None when it is off."""
    from .. import cache

    base = cache.directory()
    if base is None or not jax.config.jax_enable_compilation_cache:  # off with the compilation cache
        return None
    try:
        import flatbuffers  # noqa: F401  (jax.export's serializer)
    except ImportError:
        return None
    return os.path.join(base, "programs")


def reference_key(ref) -> str | None:
    """A built-in reference's name; None for any other (it has no identity across processes)."""
    from ..model.references import REFERENCES

    return ref.name if REFERENCES.get(getattr(ref, "name", None)) is ref else None


def program_key(prog) -> str | None:
    """The static part of a program's key (None when it cannot be stored: a user reference)."""
    parts = []
    for f in dataclasses.fields(prog):
        v = getattr(prog, f.name)
        if f.name == "reference":
            v = reference_key(v)
            if v is None:
                return None
        parts.append(f"{f.name}={v!r}")
    return ",".join(parts)


def _aval(leaf):
    a = jax.typeof(leaf) if hasattr(jax, "typeof") else jax.api_util.shaped_abstractify(leaf)
    return (tuple(a.shape), str(a.dtype), bool(getattr(a, "weak_type", False)))


def jit(make, name: str, static_key: str | None, donate: tuple = (), mesh=None):
    """``jax.jit`` of ``make()``, through the store when ``static_key`` names the program (None: a
    program that cannot be stored, e.g. of a user reference; then it is a plain ``jax.jit``).
    ``mesh``: the device mesh of a multi-device (``shard_map``) program, None for one device."""
    if static_key is None:
        return jax.jit(make(), donate_argnums=tuple(donate))
    return StoredFunction(make, name, static_key, donate, mesh)


class StoredFunction:
    """``make()``'s function jit-compiled per argument shapes, its traced program kept in the store
    under ``name`` + ``static_key``; ``donate``: positional arguments whose buffers may be reused
    (as ``jax.jit``'s ``donate_argnums``).  ``make`` (no arguments, returns the function) is called
    only when a program must be traced: one loaded from the store needs none of its Python.  With
    the store off it is a plain ``jax.jit``."""

    def __init__(self, make, name: str, static_key: str, donate: tuple = (), mesh=None):
        self._make, self._name, self._static, self._donate = make, name, static_key, tuple(donate)
        self._mesh = mesh
        self._folder = directory()
        self._jit = jax.jit(make(), donate_argnums=self._donate) if self._folder is None else None
        self._calls = {}

    def __call__(self, *args):
        if self._jit is not None:
            return self._jit(*args)
        leaves, in_tree = jax.tree_util.tree_flatten(args)
        avals = tuple(_aval(x) for x in leaves)
        if self._mesh is not None:  # each argument's partition over the devices is part of the program
            avals = tuple(a + (str(_spec(x)),) for a, x in zip(avals, leaves))
        run = self._calls.get((in_tree, avals))
        if run is None:
            run = self._calls[(in_tree, avals)] = self._build(args, leaves, in_tree, avals)
        return run(*leaves)

    def lower(self, *args):
        """``jax.jit(fn).lower(*args)`` (not through the store: what a cold compile costs)."""
        return jax.jit(self._make(), donate_argnums=self._donate).lower(*args)

    def _donated_leaves(self, args):
        idx, start = [], 0
        for i, a in enumerate(args):
            n = len(jax.tree_util.tree_leaves(a))
            if i in self._donate:
                idx += range(start, start + n)
            start += n
        return tuple(idx)

    def _key(self, in_tree, avals) -> str:
        import jaxlib

        devices = 1 if self._mesh is None else (tuple(self._mesh.axis_names), tuple(self._mesh.devices.shape))
        text = repr((FORMAT, _source(), jax.__version__, jaxlib.__version__, jax.default_backend(),
                     bool(jax.config.jax_enable_x64), self._name,
                     self._static, str(in_tree), avals, devices))
        return hashlib.sha256(text.encode()).hexdigest()[:40]

    def _build(self, args, leaves, in_tree, avals):
        """The callable (flat leaves -> output pytree) for one argument structure and shapes."""
        from jax import export

        donate = self._donated_leaves(args)
        path = os.path.join(self._folder, f"{self._name}-{self._key(in_tree, avals)}.jaxprog")
        shardings = None
        if self._mesh is not None:  # the arguments' partitions over the mesh (lanes split, the rest replicated)
            from jax.sharding import NamedSharding

            shardings = tuple(NamedSharding(self._mesh, _spec(x)) for x in leaves)

        def calling(exp, out_tree):
            # a multi-device program is called on its mesh, as exported: arguments not yet placed
            # (NumPy values, uncommitted arrays) are placed there, as jax.jit of the program does
            call = jax.jit(exp.call, donate_argnums=donate) if shardings is None else \
                jax.jit(exp.call, in_shardings=shardings, donate_argnums=donate)
            compiled = []

            def run(*xs):
                if not compiled:  # compiled (or loaded) once across processes, then jit's own cache
                    _compile_once(call, xs, path)
                    compiled.append(True)
                return jax.tree_util.tree_unflatten(out_tree, call(*xs))

            return run

        if os.path.exists(path):
            try:
                with open(path, "rb") as fh:
                    blob, out_tree = pickle.load(fh)
                run = calling(export.deserialize(bytearray(blob)), out_tree)
                os.utime(path)  # least recently used goes first
                return run
            except Exception:  # a truncated or foreign file: export again and replace it
                pass
        fn, out = self._make(), {}

        def flat(*xs):
            res = fn(*jax.tree_util.tree_unflatten(in_tree, xs))
            ys, out["tree"] = jax.tree_util.tree_flatten(res)
            return ys

        try:
            if shardings is None:
                specs = [jax.ShapeDtypeStruct(a[0], a[1], weak_type=a[2]) for a in avals]
                exp = export.export(jax.jit(flat))(*specs)
            else:
                specs = [jax.ShapeDtypeStruct(a[0], a[1], weak_type=a[2], sharding=sh) for a, sh in zip(avals, shardings)]
                exp = export.export(jax.jit(flat, in_shardings=shardings))(*specs)
            blob = exp.serialize()
        except Exception:  # a program jax.export refuses (e.g. a custom call it does not guarantee)
            jitted = jax.jit(flat, donate_argnums=donate)  # run it as a plain jit, not stored

            def run(*xs):
                ys = jitted(*xs)  # its trace sets out["tree"]
                return jax.tree_util.tree_unflatten(out["tree"], ys)

            return run
        _write(self._folder, path, pickle.dumps((blob, out["tree"])))
        return calling(exp, out["tree"])


def _lock_path(path: str) -> str:
    """The compile lock of the entry ``path`` (in ``program-locks/``, so ``programs/`` holds only
    entries); its folder is made here."""
    folder = os.path.join(os.path.dirname(os.path.dirname(path)), "program-locks")
    os.makedirs(folder, exist_ok=True)
    return os.path.join(folder, os.path.basename(path).replace(".jaxprog", ".lock"))


def _compile_once(call, xs, path: str) -> None:
    """Compile ``call`` for the arguments ``xs`` holding ``path``'s compile lock: a process that
    finds it held waits (saying so through :func:`blfdsc_jax.cache.waiting`), then loads the
    executable the holder put in the compilation cache.  ``call(*xs)`` then runs that executable
    (``lower().compile()`` fills the same cache as a call; nothing is compiled twice in a process).
    Without a usable lock (a read-only directory, a wait over :data:`COMPILE_WAIT_S`) it compiles
    at the call, as before."""
    import filelock

    from .. import cache

    try:
        lock = filelock.FileLock(_lock_path(path))
        try:
            lock.acquire(timeout=0)
        except filelock.Timeout:
            cache.waiting()
            lock.acquire(timeout=COMPILE_WAIT_S)
    except (filelock.Timeout, OSError):
        return
    try:
        call.lower(*xs).compile()
    finally:
        lock.release()


def _spec(x):
    """The PartitionSpec of an argument of a multi-device program: its own when it is laid out over
    a mesh, replicated otherwise (a NumPy value, or a JAX array not yet placed)."""
    from jax.sharding import NamedSharding, PartitionSpec

    sh = getattr(x, "sharding", None)
    return sh.spec if isinstance(sh, NamedSharding) else PartitionSpec()


def _write(folder: str, path: str, data: bytes) -> None:
    tmp = None
    try:
        os.makedirs(folder, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-")
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
        tmp = None
        entries = sorted((e for e in os.scandir(folder) if e.name.endswith(".jaxprog")),
                         key=lambda e: e.stat().st_mtime)
        for e in entries[:-MAX_ENTRIES]:
            os.unlink(e.path)
            with contextlib.suppress(OSError):  # its compile lock, if it was ever compiled here
                os.unlink(_lock_path(e.path))
    except OSError:  # a read-only or full disk: run without storing
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
