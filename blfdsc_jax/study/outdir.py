"""Output directories a command owns: claimed by an identity file, reused, or replaced safely.

A command that writes a directory (``blfdsc sweep``; later ones such as ``frontier``) describes
what it writes with a :class:`Layout`: a *marker* file holding the identity of what the directory
is for (a sweep's ``study.json``), written atomically before anything else, plus the files and
folders it creates.  :func:`claim` then

* creates the directory with its marker, or reuses it when the marker holds the same identity
  (a resume; several processes starting at the same moment all succeed: the marker is created
  exclusively, and a process that finds a directory holding only another process's half-written
  marker claims it the same way and then verifies);
* refuses a directory holding another identity, saying what differs, unless ``force``;
* with ``force`` removes only the layout's own entries, and only in a directory its marker
  identifies; a directory with anything else in it (or no marker) is refused, naming an entry.

Files are written with :func:`atomic_write` (a temporary name in the same folder, then
``os.replace``), so an interrupted write never leaves a partial file under a final name.
"""

from __future__ import annotations

import fnmatch
import json
import os
import re
import shutil
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

TMP = ".tmp"
"""Temporary files are ``<final name>.tmp<pid>``: per process, because several may share a directory."""


class OutDirError(ValueError):
    """An output directory that cannot be used; one line naming the directory and the rule."""


@dataclass(frozen=True)
class Layout:
    """What a command writes into its output directory.

    ``marker``: the identity file; ``files``: other top-level files; ``dirs``: folders, each with
    the glob patterns of the entries the command writes inside it.  Temporary versions
    (``NAME.tmp<pid>``, :func:`atomic_write`) of all of them are the command's too.
    """

    what: str  # "sweep": used in messages
    marker: str
    files: tuple[str, ...] = ()
    dirs: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    def describe(self) -> str:
        return ", ".join([self.marker, *self.files] + [f"{d}/{'|'.join(p)}" for d, p in self.dirs.items()])

    def owns(self, name: str) -> bool:
        """Is a top-level entry ``name`` one this layout writes (or a temporary ``NAME.tmp<pid>`` of one)?"""
        m = re.fullmatch(rf"(.+){re.escape(TMP)}\d+", name)
        return (m.group(1) if m else name) in (self.marker, *self.files) or name in self.dirs


def atomic_write(path: str, data: bytes | str) -> None:
    """Write ``data`` to ``path`` so that ``path`` is either absent, the old file or the whole new one.

    Test hook: ``BLFDSC_TEST_KILL_MID_WRITE=<file name>`` kills the process with SIGKILL after
    half of that file's bytes reached the disk (the interrupted write the tests check).
    """
    raw = data.encode() if isinstance(data, str) else data
    tmp = f"{path}{TMP}{os.getpid()}"
    with open(tmp, "wb") as fh:
        if os.environ.get("BLFDSC_TEST_KILL_MID_WRITE") == os.path.basename(path):
            fh.write(raw[: len(raw) // 2])
            fh.flush()
            os.fsync(fh.fileno())
            os.kill(os.getpid(), 9)
        fh.write(raw)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def foreign_entries(out_dir: str, layout: Layout) -> list[str]:
    """Entries of ``out_dir`` (relative paths, sorted) that ``layout`` does not write."""
    out = []
    for name in sorted(os.listdir(out_dir)):
        full = os.path.join(out_dir, name)
        if name in layout.dirs and os.path.isdir(full) and not os.path.islink(full):
            pats = [p for p in layout.dirs[name]] + [p + TMP + "[0-9]*" for p in layout.dirs[name]]
            out += [f"{name}/{e}" for e in sorted(os.listdir(full))
                    if not (os.path.isfile(os.path.join(full, e)) and any(fnmatch.fnmatch(e, p) for p in pats))]
        elif not (layout.owns(name) and name not in layout.dirs and os.path.isfile(full)):
            out.append(name + ("/" if os.path.isdir(full) else ""))
    return out


def remove_owned(out_dir: str, layout: Layout) -> None:
    """Delete the layout's entries except the marker (call only after :func:`foreign_entries` is empty)."""
    for name in os.listdir(out_dir):
        full = os.path.join(out_dir, name)
        if name == layout.marker:
            continue
        if name in layout.dirs:
            shutil.rmtree(full)
        elif layout.owns(name):
            os.remove(full)


def read_marker(out_dir: str, layout: Layout) -> dict | None:
    """The marker's contents; None if there is none; :class:`OutDirError` if it is not one of ours."""
    path = os.path.join(out_dir, layout.marker)
    try:
        with open(path) as fh:
            text = fh.read()
    except FileNotFoundError:
        return None
    except OSError as e:
        raise OutDirError(f"output directory {out_dir!r}: cannot read {layout.marker} ({e.strerror})") from None
    try:
        rec = json.loads(text)
    except ValueError:
        rec = None
    if not isinstance(rec, dict) or "config" not in rec:
        raise OutDirError(f"output directory {out_dir!r}: {layout.marker} is not a blfdsc {layout.what} record; "
                          "choose another --out")
    return rec


def claim(out_dir: str, layout: Layout, marker: Mapping[str, Any], *, force: bool = False) -> bool:
    """Make ``out_dir`` the directory of ``marker`` (a JSON-able dict whose ``"config"`` is the identity).

    Returns True when the directory was created (or replaced with ``force``), False when it already
    was this identity's (resume).  Raises :class:`OutDirError` (nothing changed) otherwise.
    """
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise OutDirError(f"output directory {out_dir!r} is a file")
    existing = read_marker(out_dir, layout) if os.path.isdir(out_dir) else None
    if existing is None:
        others = [e + ("/" if os.path.isdir(os.path.join(out_dir, e)) else "")
                  for e in sorted(os.listdir(out_dir) if os.path.isdir(out_dir) else ())
                  if not e.startswith(layout.marker + TMP)]  # another process's marker being written
        if others:
            raise OutDirError(f"output directory {out_dir!r} holds {others[0]!r} but no {layout.marker}: it is not a "
                              f"blfdsc {layout.what}'s, and --force removes only a {layout.what}'s own files; "
                              "choose another --out")
        if _create_marker(out_dir, layout, marker):
            return True
        return claim(out_dir, layout, marker, force=force)  # lost the race: verify the winner's marker
    if existing["config"] == marker["config"]:
        return False
    if not force:
        raise OutDirError(f"output directory {out_dir!r} holds a different {_noun(layout)} "
                          f"({differences(existing['config'], marker['config'])}); "
                          "use --force to replace it or --out to choose another")
    foreign = foreign_entries(out_dir, layout)
    if foreign:
        raise OutDirError(f"output directory {out_dir!r} holds {foreign[0]!r}, which blfdsc did not write; "
                          f"--force removes only a {layout.what}'s own files ({layout.describe()}): "
                          "move it away or choose another --out")
    remove_owned(out_dir, layout)
    atomic_write(os.path.join(out_dir, layout.marker), _dump(marker))
    return True


def _noun(layout: Layout) -> str:
    return "study" if layout.what == "sweep" else layout.what


def _dump(marker) -> str:
    return json.dumps(marker, indent=1)


def _create_marker(out_dir: str, layout: Layout, marker) -> bool:
    """Create the directory and its marker exclusively; False if another process's marker got there first.

    Test hook: ``BLFDSC_TEST_CLAIM_PAUSE=<path>`` waits (at most 120 s) between the two steps,
    with the directory holding only the half-made marker, until ``path`` exists.
    """
    os.makedirs(out_dir, exist_ok=True)
    path = os.path.join(out_dir, layout.marker)
    tmp = f"{path}{TMP}{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(_dump(marker))
        fh.flush()
        os.fsync(fh.fileno())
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
