"""Output directories a command owns: claimed by an identity file, reused, or replaced safely.

A command that writes a directory (``blfdsc sweep``, ``blfdsc frontier``) describes what it writes
with a :class:`Layout`: a *marker* file holding the identity of what the directory is for (a
sweep's ``study.json``), written atomically before anything else, plus the files and folders it
creates.  :func:`claim` then

* creates the directory with its marker, or reuses it when the marker holds the same identity
  (a resume, decided by :attr:`Layout.resume`: a sweep compares what determines its numbers, not
  how it was written; several processes starting at the same moment all succeed: the marker is
  created exclusively, and a process that finds a directory holding only another process's
  half-written marker claims it the same way and then verifies);
* refuses a directory holding another identity, saying what differs, unless ``force``;
* with ``force`` removes only files the command wrote, and only in a directory its marker
  identifies; a directory with anything else in it (or no marker) is refused, naming an entry.

Which files the command wrote: a layout with a ``manifest`` (sweeps, frontiers) records every file
it writes there, with its sha256, in that JSON file (:class:`Manifest`, rewritten atomically under
a lock on the marker), and a file counts as the command's only while its bytes still have the
recorded hash; anything else (a file of yours, one ``blfdsc plot`` drew, one you edited) is refused,
and :meth:`Manifest.write` never replaces such a file either (a resume rewriting results.nc).
Messages name ``force`` and another directory in the caller's words (:data:`API`, :data:`CLI`).
A directory written before manifests existed (no manifest file) counts only the exact names the
command writes (:attr:`Layout.writes`) as its own, and gets its manifest from those on a resume.
A layout without a manifest (the example scripts') owns its exact file names and its folders'
patterns.  Temporary files ``NAME.tmp<pid>`` of a killed write count with their ``NAME``.

Files are written with :func:`atomic_write` (a temporary name in the same folder, then
``os.replace``), so an interrupted write never leaves a partial file under a final name.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import hashlib
import json
import os
import re
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

TMP = ".tmp"
"""Temporary files are ``<final name>.tmp<pid>``: per process, because several may share a directory."""
MANIFEST_FORMAT = 1


class OutDirError(ValueError):
    """An output directory that cannot be used; one line naming the directory and the rule."""


@dataclass(frozen=True)
class Options:
    """How a message names the choices its reader has: ``force`` (replace the directory) and
    ``another`` (the other place to write), as the caller spells them."""

    force: str
    another: str


API = Options(force="force=True", another="another output directory")
"""The words of the Python API (``bj.run_study(..., force=True)``): the default."""
CLI = Options(force="--force", another="another --out")
"""The words of the command line."""


@dataclass(frozen=True)
class Layout:
    """What a command writes into its output directory.

    ``marker``: the identity file; ``files``: other top-level files; ``dirs``: folders, each with
    the glob patterns of the entries the command writes inside it.  Temporary versions
    (``NAME.tmp<pid>``, :func:`atomic_write`) of all of them are the command's too.

    ``manifest``: the name of the file recording what was written (:class:`Manifest`; None: no
    record, the names and patterns above decide).  ``writes(path, marker)``: with a manifest, is
    ``path`` (relative, ``/``-separated) an exact name the command writes into a directory whose
    marker holds ``marker``?  It decides for directories written before the manifest existed and
    for temporaries; without it the names and patterns above do.

    ``resume(old, new)``: why a directory whose marker's ``"config"`` is ``old`` cannot be resumed
    for ``new``, in words, or None when it can (default: they must be equal).  ``rewrites``: the
    files a resume writes again (a sweep's results.nc); with a manifest, a resume is refused while
    one of them is not the file the command recorded (you edited it, or wrote it).
    """

    what: str  # "sweep": used in messages
    marker: str
    files: tuple[str, ...] = ()
    dirs: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    manifest: str | None = None
    writes: Callable[[str, Mapping], bool] | None = None
    resume: Callable[[Mapping, Mapping], str | None] | None = None
    rewrites: tuple[str, ...] = ()

    def resume_difference(self, old: Any, new: Any) -> str | None:
        """Why ``old`` (a marker's config) cannot be resumed as ``new``; None when it can."""
        if self.resume is not None and isinstance(old, Mapping) and isinstance(new, Mapping):
            return self.resume(old, new)
        return None if old == new else differences(old, new)

    def describe(self) -> str:
        return ", ".join([self.marker, *self.files] + [f"{d}/{'|'.join(p)}" for d, p in self.dirs.items()])

    def named(self, rel: str, marker: Mapping | None) -> bool:
        """Is ``rel`` (not a temporary) one of the names this layout writes (:attr:`writes`, else the
        files and the folders' patterns)?"""
        if self.writes is not None:
            return bool(self.writes(rel, marker or {}))
        folder, _, name = rel.rpartition("/")
        if not folder:
            return rel in self.files
        return folder in self.dirs and any(fnmatch.fnmatch(name, p) for p in self.dirs[folder])


def untemp(name: str) -> str:
    """``NAME`` for a temporary ``NAME.tmp<pid>``, else ``name`` itself."""
    m = re.fullmatch(rf"(.+){re.escape(TMP)}\d+", name)
    return m.group(1) if m else name


def make_dir(path: str) -> list[str]:
    """Create directory ``path`` and its missing parents; returns those created (outermost first).

    :class:`OutDirError` (``cannot create directory PATH: WHY``, nothing left behind: the parents it
    made are removed again) when that fails, and ``cannot write in directory PATH: WHY`` for an
    existing one this process cannot write in (:func:`check_writable`).
    """
    if os.path.isdir(path):
        check_writable(path)
        return []
    if os.path.lexists(path):
        raise OutDirError(f"cannot create directory {path!r}: it exists and is not a directory")
    missing, p = [], os.path.abspath(path)
    while not os.path.lexists(p):
        missing.append(p)
        p = os.path.dirname(p)
    created = []
    try:
        for d in reversed(missing):
            try:
                os.mkdir(d)
            except FileExistsError:  # another process made it meanwhile (a distributed sweep's)
                if not os.path.isdir(d):
                    raise
                continue
            created.append(d)
    except OSError as e:
        for d in reversed(created):
            with contextlib.suppress(OSError):
                os.rmdir(d)
        raise OutDirError(f"cannot create directory {path!r}: {e.strerror}") from None
    return created


WRITE_PROBE = ".blfdsc-write-test"
"""Prefix of the empty file :func:`check_writable` creates and removes at once."""


def check_writable(path: str) -> None:
    """:class:`OutDirError` ``cannot write in directory PATH: WHY`` unless a file can be created in
    directory ``path``: tried by creating (and removing) an empty temporary file, not asked of
    ``os.access``, whose permission bits say yes to root where the filesystem still says no
    (``/proc``, ``/sys``, a read-only or root-squashed mount)."""
    import tempfile

    try:
        fd, probe = tempfile.mkstemp(prefix=WRITE_PROBE, dir=path)
    except OSError as e:
        raise OutDirError(f"cannot write in directory {path!r}: {e.strerror or os.strerror(errno.EACCES)}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.remove(probe)


def atomic_write(path: str, data: bytes | str, record: "Manifest | None" = None, own_only: bool = False) -> None:
    """Write ``data`` to ``path`` so that ``path`` is either absent, the old file or the whole new one.

    ``record``: the manifest of the output directory ``path`` lies in; the file's sha256 is recorded
    there (under its lock, just before the file takes its final name).  ``own_only`` (with
    ``record``): refuse (:class:`OutDirError`) to replace a file at ``path`` that the manifest does
    not hold with its present bytes (:meth:`Manifest.replace`).  A failed write removes its
    temporary file.

    Test hook: ``BLFDSC_TEST_KILL_MID_WRITE=<file name>`` kills the process with SIGKILL after
    half of that file's bytes reached the disk (the interrupted write the tests check).
    """
    raw = data.encode() if isinstance(data, str) else bytes(data)
    tmp = f"{path}{TMP}{os.getpid()}"
    try:
        with open(tmp, "wb") as fh:
            if os.environ.get("BLFDSC_TEST_KILL_MID_WRITE") == os.path.basename(path):
                fh.write(raw[: len(raw) // 2])
                fh.flush()
                os.fsync(fh.fileno())
                os.kill(os.getpid(), 9)
            fh.write(raw)
            fh.flush()
            os.fsync(fh.fileno())
        if record is None:
            os.replace(tmp, path)
        else:
            record.replace(tmp, path, hashlib.sha256(raw).hexdigest(), own_only=own_only)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def sha256_of(path: str) -> str:
    """The sha256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class Manifest:
    """The record of the files a command wrote into its output directory: relative path → sha256,
    in ``layout.manifest`` (JSON ``{"format": 1, "files": {...}}``, always rewritten atomically).

    Updates hold an exclusive ``flock`` on the marker file, so several processes writing one
    directory (a distributed sweep) never lose each other's records; where the filesystem has no
    locks, a lost record only makes ``--force`` refuse that file (never delete one it should not).
    """

    def __init__(self, out_dir: str, layout: Layout, options: Options = API):
        if not layout.manifest:
            raise ValueError(f"the {layout.what} layout keeps no manifest")
        self.dir, self.layout, self.options = out_dir, layout, options
        self.path = os.path.join(out_dir, layout.manifest)

    def read(self) -> dict[str, str] | None:
        """The recorded files; None if the directory has no manifest (written before manifests)."""
        rec = _read_json(self.dir, self.layout.manifest)
        if rec is _MISSING:
            return None
        files = rec.get("files") if isinstance(rec, dict) and rec.get("format") == MANIFEST_FORMAT else None
        if not isinstance(files, dict) or not all(isinstance(v, str) for v in files.values()):
            raise OutDirError(f"output directory {self.dir!r}: {self.layout.manifest} is not a blfdsc manifest; "
                              f"choose {self.options.another}")
        return files

    def _save(self, files: Mapping[str, str]) -> None:
        atomic_write(self.path, json.dumps({"format": MANIFEST_FORMAT, "files": dict(sorted(files.items()))},
                                           indent=1) + "\n")

    def relative(self, path: str) -> str:
        rel = os.path.relpath(os.path.abspath(path), os.path.abspath(self.dir))
        if rel == os.pardir or rel.startswith(os.pardir + os.sep) or os.path.isabs(rel):
            raise ValueError(f"{path!r} is not inside {self.dir!r}")
        return rel.replace(os.sep, "/")

    @contextlib.contextmanager
    def locked(self):
        """Hold the directory's lock (an exclusive flock on the marker) while the block runs."""
        try:
            import fcntl

            fd = os.open(os.path.join(self.dir, self.layout.marker), os.O_RDWR)
        except (ImportError, OSError):
            yield  # no marker (yet) or no locks here: unlocked; see the class docstring
            return
        try:
            with contextlib.suppress(OSError):
                fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)

    def replace(self, tmp: str, path: str, sha256: str, own_only: bool = False) -> None:
        """Record ``path`` with ``sha256``, then move the finished ``tmp`` there (one locked step).
        ``own_only``: first refuse (:class:`OutDirError`) if a file at ``path`` is not the one
        recorded here (:meth:`check_own`), checked under the same lock."""
        rel = self.relative(path)
        with self.locked():
            files = self.read() or {}
            if own_only:
                self._check_own(rel, files)
            files[rel] = sha256
            self._save(files)
            os.replace(tmp, path)

    def write(self, path: str, data: bytes | str) -> None:
        """:func:`atomic_write` of ``data`` to ``path`` (inside the directory), recorded here; a
        file already there is replaced only if it is the one recorded (never a file of yours, or
        one you edited since: :class:`OutDirError`, nothing written)."""
        atomic_write(path, data, record=self, own_only=True)

    def check_own(self, path: str) -> None:
        """:class:`OutDirError` if a file at ``path`` (inside the directory) is not the one recorded
        here with its present bytes: another's, or one changed since it was written."""
        self._check_own(self.relative(path), self.read() or {})

    def _check_own(self, rel: str, files: Mapping[str, str]) -> None:
        full = os.path.join(self.dir, rel)
        if not os.path.lexists(full):
            return
        if os.path.islink(full) or not os.path.isfile(full) or rel not in files:
            why = "not written"
        elif sha256_of(full) != files[rel]:
            why = "changed"
        else:
            return
        raise OutDirError(_foreign_message(self.dir, self.layout, rel, why, self.options, rewrite=True))

    def adopt(self, marker: Mapping) -> None:
        """Give a directory without a manifest one: the files present that carry a name the layout
        writes (:meth:`Layout.named`, for a directory of ``marker``), with their hashes (none for a
        new directory).  An existing manifest is kept as it is."""
        with self.locked():
            if self.read() is not None:
                return
            owned, _ = survey(self.dir, self.layout, marker, legacy=True, first=False, options=self.options)
            self._save({rel: sha256_of(os.path.join(self.dir, rel)) for rel in owned if untemp(rel) == rel})


def survey(out_dir: str, layout: Layout, marker: Mapping | None, legacy: bool = False,
           first: bool = True, options: Options = API) -> tuple[list[str], tuple[str, str] | None]:
    """(the files of ``out_dir`` the layout's command wrote, an entry it did not and why: "not
    written" or "changed") for ``--force``: relative paths, sorted; the marker and the manifest
    themselves are left out (their temporaries are in).  ``first``: stop at the first other entry.

    ``legacy``: decide by name, as for a directory without a manifest, whether it has one or not.
    """
    files = None if legacy or not layout.manifest else Manifest(out_dir, layout, options).read()
    names_only = files is None
    owned, foreign = [], None

    def why_not(rel: str, full: str) -> str | None:
        if os.path.islink(full) or not os.path.isfile(full):
            return "not written"
        folder, _, name = rel.rpartition("/")
        base = f"{folder}/{untemp(name)}" if folder else untemp(name)
        if base != rel:  # a killed write's temporary: the command's if its final name is
            ours = base in (layout.marker, layout.manifest) or layout.named(base, marker) \
                or (not names_only and base in files)
            return None if ours else "not written"
        if names_only:
            return None if layout.named(rel, marker) else "not written"
        if rel not in files:
            return "not written"
        return None if sha256_of(full) == files[rel] else "changed"

    for name in sorted(os.listdir(out_dir)):
        full = os.path.join(out_dir, name)
        if name in (layout.marker, layout.manifest) or name.startswith(WRITE_PROBE):
            continue
        if name in layout.dirs and os.path.isdir(full) and not os.path.islink(full):
            entries = [(f"{name}/{e}", os.path.join(full, e)) for e in sorted(os.listdir(full))]
        else:
            entries = [(name, full)]
        for rel, path in entries:
            why = why_not(rel, path)
            if why is None:
                owned.append(rel)
            elif foreign is None:
                foreign = (rel + ("/" if os.path.isdir(path) and not os.path.islink(path) else ""), why)
                if first:
                    return owned, foreign
    return owned, foreign


def remove_owned(out_dir: str, owned, layout: Layout) -> None:
    """Delete the files ``owned`` (from :func:`survey`), then the layout's folders left empty."""
    for rel in owned:
        with contextlib.suppress(FileNotFoundError):
            os.remove(os.path.join(out_dir, rel))
    for name in layout.dirs:
        full = os.path.join(out_dir, name)
        if os.path.isdir(full) and not os.path.islink(full):
            with contextlib.suppress(OSError):  # not empty: something arrived meanwhile; it stays
                os.rmdir(full)


_MISSING = object()


def _read_json(out_dir: str, name: str):
    """The parsed JSON file ``name`` of an output directory: ``_MISSING`` if there is none, None if
    it is not JSON; :class:`OutDirError` (one line) if it cannot be read."""
    try:
        with open(os.path.join(out_dir, name)) as fh:
            text = fh.read()
    except FileNotFoundError:
        return _MISSING
    except OSError as e:
        raise OutDirError(f"output directory {out_dir!r}: cannot read {name} ({e.strerror})") from None
    try:
        return json.loads(text)
    except ValueError:
        return None


def read_marker(out_dir: str, layout: Layout, options: Options = API) -> dict | None:
    """The marker's contents; None if there is none; :class:`OutDirError` if it is not one of ours."""
    rec = _read_json(out_dir, layout.marker)
    if rec is _MISSING:
        return None
    if not isinstance(rec, dict) or "config" not in rec:
        raise OutDirError(f"output directory {out_dir!r}: {layout.marker} is not a blfdsc {layout.what} record; "
                          f"choose {options.another}")
    return rec


def _transient(name: str, layout: Layout) -> bool:
    """Another process's entry of the moment: its marker being written, or its writability probe."""
    return name.startswith(layout.marker + TMP) or name.startswith(WRITE_PROBE)


def claim(out_dir: str, layout: Layout, marker: Mapping[str, Any], *, force: bool = False,
          options: Options = API) -> bool:
    """Make ``out_dir`` the directory of ``marker`` (a JSON-able dict whose ``"config"`` is the identity).

    Returns True when the directory was created (or replaced with ``force``), False when it already
    was this identity's (resume: :meth:`Layout.resume_difference` finds none; the marker there is
    kept as it is).  Raises :class:`OutDirError` (nothing changed) otherwise, also when the
    directory cannot be created or written, or a resume would rewrite a file of :attr:`Layout.rewrites`
    that is not the one the command recorded.  ``options``: how the messages name ``force`` and
    another directory (:data:`API`, :data:`CLI`).
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise OutDirError(f"output directory {out_dir!r} is a file")
    existing = read_marker(out_dir, layout, options) if os.path.isdir(out_dir) else None
    if existing is None:
        others = [e + ("/" if os.path.isdir(os.path.join(out_dir, e)) else "")
                  for e in sorted(os.listdir(out_dir) if os.path.isdir(out_dir) else ())
                  if not _transient(e, layout)]
        if others:
            raise OutDirError(f"output directory {out_dir!r} holds {others[0]!r} but no {layout.marker}: it is not a "
                              f"blfdsc {layout.what}'s, and {options.force} removes only a {layout.what}'s own files; "
                              f"choose {options.another}")
        if _create_marker(out_dir, layout, marker):
            _adopt(out_dir, layout, marker, options)
            return True
        return claim(out_dir, layout, marker, force=force, options=options)  # lost the race: verify the winner's
    why = layout.resume_difference(existing["config"], marker["config"])
    if why is None:
        _adopt(out_dir, layout, existing, options)  # a directory written before manifests: its own names recorded
        if layout.manifest:
            for rel in layout.rewrites:
                Manifest(out_dir, layout, options).check_own(os.path.join(out_dir, rel))
        return False
    if not force:
        raise OutDirError(f"output directory {out_dir!r} holds a different {_noun(layout)} ({why}); "
                          f"use {options.force} to replace it or choose {options.another}")
    owned, foreign = survey(out_dir, layout, existing, options=options)
    if foreign:
        raise OutDirError(_foreign_message(out_dir, layout, *foreign, options))
    try:
        remove_owned(out_dir, owned, layout)
        if layout.manifest:
            Manifest(out_dir, layout, options)._save({})
        atomic_write(os.path.join(out_dir, layout.marker), _dump(marker))
    except OSError as e:
        raise OutDirError(f"output directory {out_dir!r}: cannot replace it ({e.strerror})") from None
    return True


def _foreign_message(out_dir: str, layout: Layout, entry: str, why: str, options: Options = API,
                     rewrite: bool = False) -> str:
    """An entry the command did not write (``why``: "not written" or "changed"), and the rule that
    keeps it: ``--force`` removes only the command's own files, or (``rewrite``) a resume writes
    only over them."""
    head = f"output directory {out_dir!r} holds {entry!r}, "
    if why == "changed":
        head += (f"which changed since blfdsc wrote it (its sha256 is not the one in {layout.manifest}), "
                 "so it counts as yours")
    else:
        head += "which blfdsc did not write"
    if rewrite:
        rule = f"a resume writes it again, and blfdsc writes only over the files it recorded in {layout.manifest}"
    elif not layout.manifest:
        rule = f"{options.force} removes only a {layout.what}'s own files ({layout.describe()})"
    elif os.path.exists(os.path.join(out_dir, layout.manifest)):
        rule = f"{options.force} removes only the files a {layout.what} recorded in {layout.manifest}"
    else:
        rule = (f"{options.force} removes only the names a {layout.what} writes from a directory older than "
                f"{layout.manifest}")
    return f"{head}; {rule}: move it away or choose {options.another}"


def _adopt(out_dir: str, layout: Layout, marker: Mapping, options: Options = API) -> None:
    if layout.manifest:
        try:
            Manifest(out_dir, layout, options).adopt(marker)
        except OSError as e:
            raise OutDirError(f"output directory {out_dir!r}: cannot write {layout.manifest} ({e.strerror})") from None


def _noun(layout: Layout) -> str:
    return "study" if layout.what == "sweep" else layout.what


def _dump(marker) -> str:
    return json.dumps(marker, indent=1)


def _create_marker(out_dir: str, layout: Layout, marker) -> bool:
    """Create the directory and its marker exclusively; False if another process's marker got there first.

    Test hook: ``BLFDSC_TEST_CLAIM_PAUSE=<path>`` waits (at most 120 s) between the two steps,
    with the directory holding only the half-made marker, until ``path`` exists.
    """
    created = make_dir(out_dir)
    path = os.path.join(out_dir, layout.marker)
    tmp = f"{path}{TMP}{os.getpid()}"
    try:
        with open(tmp, "w") as fh:
            fh.write(_dump(marker))
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        for d in reversed(created):
            with contextlib.suppress(OSError):
                os.rmdir(d)
        raise OutDirError(f"output directory {out_dir!r}: cannot write {layout.marker} ({e.strerror})") from None
    pause = os.environ.get("BLFDSC_TEST_CLAIM_PAUSE")
    if pause:
        t0 = time.monotonic()
        while not os.path.exists(pause) and time.monotonic() - t0 < 120:
            time.sleep(0.05)
    try:
        os.link(tmp, path)  # atomic and exclusive: fails if the marker exists
        return True
    except FileExistsError:
        return False
    except OSError:  # a filesystem without hard links: last writer wins, then the caller verifies
        if os.path.exists(path):
            return False
        os.replace(tmp, path)
        return True
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


# ----------------------------------------------------------------------------- what differs

def differences(old: Any, new: Any, limit: int = 3) -> str:
    """Readable differences between two identities, e.g. ``horizon 10 there, 0.5 here``.

    Dicts are compared key by key (dotted names), lists of dicts with a ``name`` by name.
    """
    found = []
    _diff(old, new, "", found)
    if not found:
        return "same settings, other format"
    more = f"; and {len(found) - limit} more" if len(found) > limit else ""
    return "; ".join(found[:limit]) + more


def _named(v) -> bool:
    return isinstance(v, list) and v and all(isinstance(e, dict) and "name" in e for e in v)


def _diff(old, new, key, found):
    if old == new:
        return
    if _named(old) and _named(new):
        names_old, names_new = [e["name"] for e in old], [e["name"] for e in new]
        if names_old != names_new:
            found.append(f"{key} {', '.join(names_old)} there, {', '.join(names_new)} here")
            return
        old, new = {e["name"]: e for e in old}, {e["name"]: e for e in new}
    if isinstance(old, dict) and isinstance(new, dict):
        for k in list(new) + [k for k in old if k not in new]:
            _diff(old.get(k, "unset"), new.get(k, "unset"), f"{key}.{k}" if key else str(k), found)
        return
    found.append(f"{key} {_short(old)} there, {_short(new)} here")


def _short(v, width: int = 40) -> str:
    if isinstance(v, float):
        text = f"{v:g}"
    elif isinstance(v, list) and all(isinstance(e, (int, float)) for e in v):
        text = "[" + ", ".join(f"{e:g}" for e in v) + "]"
    else:
        text = v if isinstance(v, str) else json.dumps(v)
    return text if len(text) <= width else text[: width - 3] + "..."
