"""Output safety (issues 14 and 23): --force never deletes a user's files (only those a sweep or
frontier recorded in its manifest, unchanged), damaged chunks heal, resumes never mix code versions,
processes starting one sweep at the same moment all succeed, an --out that cannot be written is one
line before anything runs, and plot says what it cannot read and writes the format its --out names.

One uninterrupted 3x2 sweep (3 chunks of 2 cells, 0.02 s) is the reference every healed or raced
run must reproduce exactly: same code, same devices, so every number and every attribute agrees
(``xarray.testing.assert_identical``, attributes included: none differs legitimately here).
"""

import io
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import pytest
import xarray as xr

import blfdsc_jax as bj
from blfdsc_jax.cli import main
from blfdsc_jax.study import chunks as C, engine as E, outdir, spec as S

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
AXES = ["--axis", "k_zeta=4:10:3", "--axis", "theta0=0,0.6"]
FAST = ["--horizon", "0.02", "--chunk", "2", "--quiet"]
# subprocesses inherit the session's two host devices from XLA_FLAGS (conftest), whatever the core count
SUB_ENV = dict(os.environ)


def study(horizon=0.02):
    st = S.Study(name="cli")
    st.axes = [S.parse_axis("k_zeta", "4:10:3"), S.parse_axis("theta0", "0,0.6")]
    st.horizon, st.chunk = horizon, 2
    return st


def run(out, stream=None, report=None):
    return bj.run_study(study(), str(out), progress=False, heatmaps=False, stream=stream, report=report)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("safety") / "ref"
    run(out)
    return out


def load(out):
    return bj.load_results(str(out))


def one_line_error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("blfdsc: error: "), err
    return err[0]


def snapshot(path):
    """Every file under ``path`` with its bytes (to show that nothing changed)."""
    out = {}
    for root, _, files in os.walk(path):
        for f in files:
            full = os.path.join(root, f)
            with open(full, "rb") as fh:
                out[os.path.relpath(full, path)] = fh.read()
    return out


# ----------------------------------------------------------------------------- --force

def test_a_directory_of_user_files_is_refused_with_and_without_force(tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "data").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes")
    (out / "data" / "run.csv").write_text("1,2,3")
    before = snapshot(out)
    for force in ([], ["--force"]):
        msg = one_line_error(capsys, ["sweep", *AXES, *FAST, "--out", str(out), *force])
        assert "holds 'data/' but no study.json" in msg and "--force removes only a sweep's own files" in msg, msg
    assert snapshot(out) == before


def test_force_refuses_a_sweep_directory_holding_a_foreign_file(reference, tmp_path, capsys):
    out = tmp_path / "sweep"
    shutil.copytree(reference, out)
    (out / "notes.txt").write_text("keep me")
    before = snapshot(out)
    argv = ["sweep", *AXES, "--horizon", "0.03", "--chunk", "2", "--quiet", "--out", str(out)]
    msg = one_line_error(capsys, argv)  # without --force: another study, saying what differs
    assert "holds a different study (horizon 0.02 there, 0.03 here)" in msg and "--force" in msg, msg
    msg = one_line_error(capsys, argv + ["--force"])
    assert "holds 'notes.txt', which blfdsc did not write" in msg, msg
    assert snapshot(out) == before
    (out / "notes.txt").unlink()
    (out / "heatmaps").mkdir()
    (out / "heatmaps" / "draft.txt").write_text("inside a folder the sweep writes, but not a file it writes")
    msg = one_line_error(capsys, argv + ["--force"])
    assert "holds 'heatmaps/draft.txt'" in msg, msg


def test_force_replaces_only_the_sweeps_own_files(reference, tmp_path, capsys):
    out = tmp_path / "sweep"
    shutil.copytree(reference, out)
    (out / "chunks" / "chunk_00002.npz.tmp123").write_bytes(b"half a chunk")  # left by a killed process
    assert main(["sweep", *AXES, "--horizon", "0.03", "--chunk", "2", "--quiet", "--force", "--out", str(out)]) == 0
    assert sorted(os.listdir(out)) == ["chunks", "heatmaps", "manifest.json", "results.nc", "study.json"]
    assert sorted(os.listdir(out / "chunks")) == [f"chunk_0000{i}.npz" for i in range(3)]
    assert json.loads((out / "study.json").read_text())["config"]["horizon"] == 0.03
    assert load(out).attrs["horizon"] == 0.03


def test_the_owned_list_is_one_reusable_layout(tmp_path):
    """A later command claims its own directories with its own layout (e.g. a frontier's)."""
    layout = outdir.Layout("frontier", "frontier.json", files=("frontier.nc",), dirs={"runs": ("run_*.npz",)})
    d = tmp_path / "f"
    assert outdir.claim(str(d), layout, {"config": {"along": "k_zeta"}}) is True
    assert outdir.claim(str(d), layout, {"config": {"along": "k_zeta"}}) is False  # the same: resume
    (d / "runs").mkdir()
    (d / "runs" / "run_1.npz").write_bytes(b"x")
    (d / "frontier.nc").write_bytes(b"x")
    with pytest.raises(outdir.OutDirError, match=r"different frontier \(along k_zeta there, theta0 here\)"):
        outdir.claim(str(d), layout, {"config": {"along": "theta0"}})
    assert outdir.claim(str(d), layout, {"config": {"along": "theta0"}}, force=True) is True
    assert sorted(os.listdir(d)) == ["frontier.json"]
    assert E.SWEEP_LAYOUT.marker == "study.json" and "results.nc" in E.SWEEP_LAYOUT.files


# ----------------------------------------------------------------------------- healing chunks

def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _garbage(path):
    path.write_bytes(np.random.default_rng(14).bytes(path.stat().st_size))


def _rewrite(path, edit):
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _other_identity(path):
    def edit(a):
        meta = json.loads(str(a[C.META]))
        meta["identity"]["source_hash"] = "0" * 16  # valid checksum, other code
        a[C.META] = np.array(json.dumps(meta))
    _rewrite(path, edit)


def _flipped_value(path):
    def edit(a):
        a["final_position_error"] = a["final_position_error"] + 1.0  # the metadata untouched
    _rewrite(path, edit)


def _no_metadata(path):
    _rewrite(path, lambda a: a.pop(C.META))


DAMAGE = [(_truncate, "unreadable"), (_garbage, "unreadable"), (_other_identity, "was computed by other code "
          "(source_hash 0000000000000000 there"), (_flipped_value, "fails its checksum"),
          (_no_metadata, "has no checksum")]


@pytest.mark.parametrize("damage,why", DAMAGE, ids=[d.__name__.strip("_") for d, _ in DAMAGE])
def test_a_bad_chunk_is_recomputed_with_one_warning(reference, tmp_path, damage, why):
    out = tmp_path / "resume"
    shutil.copytree(reference, out)
    (out / "results.nc").unlink()
    damage(out / "chunks" / "chunk_00001.npz")
    err, report = io.StringIO(), E.RunReport()
    run(out, stream=err, report=report)
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("blfdsc: warning: chunk 2/3 (") and why in lines[0], lines
    assert lines[0].endswith("; recomputing it")
    assert (report.reused, report.computed, [c for c, _ in report.rejected]) == (2, 1, [1])
    xr.testing.assert_identical(load(out), load(reference))


def test_the_summary_counts_recomputed_chunks(reference, tmp_path, capsys):
    out = tmp_path / "resume"
    shutil.copytree(reference, out)
    _garbage(out / "chunks" / "chunk_00000.npz")
    assert main(["sweep", *AXES, *FAST, "--out", str(out)]) == 0
    o, e = capsys.readouterr()
    assert "chunks: 1 computed (1 of them recomputed: damaged, unreadable or from other code), 2 reused" in o
    assert e.count("blfdsc: warning: chunk 1/3") == 1


def test_an_interrupted_write_leaves_nothing_a_resume_trusts(reference, tmp_path):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "blfdsc_jax.cli", "sweep", *AXES, *FAST, "--out", str(out)]
    env = dict(SUB_ENV, BLFDSC_TEST_KILL_MID_WRITE="chunk_00001.npz")
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == -9, proc.stderr  # SIGKILL with half of chunk 2's bytes on disk
    names = sorted(os.listdir(out / "chunks"))
    assert names[0] == "chunk_00000.npz" and len(names) == 2 and names[1].startswith("chunk_00001.npz.tmp")
    assert os.path.getsize(out / "chunks" / names[1]) > 0 and not (out / "results.nc").exists()
    err = io.StringIO()
    run(out, stream=err)
    assert err.getvalue() == ""  # the partial file is no chunk: nothing to warn about
    xr.testing.assert_identical(load(out), load(reference))


# ----------------------------------------------------------------------------- starting together

def test_processes_starting_one_sweep_at_the_same_moment_all_succeed(reference, tmp_path):
    """Two processes pause between creating the directory (holding only their half-made study.json)
    and publishing study.json, until a third one (this process) has found that partial directory,
    claimed it and finished the whole sweep; then both publish: they lose, verify and resume."""
    out, release = tmp_path / "race", tmp_path / "release"
    env = dict(SUB_ENV, BLFDSC_TEST_CLAIM_PAUSE=str(release))
    cmd = [sys.executable, "-m", "blfdsc_jax.cli", "sweep", *AXES, *FAST, "--out", str(out)]
    procs = [subprocess.Popen(cmd, env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    try:
        t0 = time.monotonic()
        while len([f for f in os.listdir(out) if f.startswith("study.json.tmp")] if out.exists() else []) < 2:
            assert time.monotonic() - t0 < 240 and all(p.poll() is None for p in procs), "processes did not pause"
            time.sleep(0.05)
        assert not (out / "study.json").exists()  # the race: a directory without its study record
        run(out)
        assert (out / "results.nc").exists()
    finally:
        release.write_text("go")
        outs = [p.communicate(timeout=300) for p in procs]
    for p, (so, se) in zip(procs, outs):
        assert p.returncode == 0, se[-2000:]
        assert "wrote" in so
    assert not [f for f in os.listdir(out) if ".tmp" in f]
    xr.testing.assert_identical(load(out), load(reference))
    # all three wrote chunks, results.nc and (the two CLI runs) the same heatmaps at once: the
    # manifest kept every record, each with the bytes on disk (else --force would refuse a file)
    owned, foreign = outdir.survey(str(out), E.SWEEP_LAYOUT, json.loads((out / "study.json").read_text()))
    assert foreign is None and "heatmaps/status.png" in owned and "results.nc" in owned, foreign


def test_a_different_study_racing_for_the_directory_is_refused(tmp_path):
    """The exclusive claim: whoever publishes study.json first owns the directory."""
    layout = E.SWEEP_LAYOUT
    d = tmp_path / "d"
    d.mkdir()
    (d / "study.json.tmp999").write_text("{}")  # another process's half-made record: not foreign
    assert outdir.claim(str(d), layout, {"config": {"horizon": 1.0}}) is True
    with pytest.raises(outdir.OutDirError, match="holds a different study"):
        outdir.claim(str(d), layout, {"config": {"horizon": 2.0}})


# ----------------------------------------------------------------------------- issue 23: what --force may delete

def _sha256(path):
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


FORCE_ARGV = ["sweep", *AXES, "--horizon", "0.03", "--chunk", "2", "--quiet", "--force"]  # another study: --force replaces


def _no_rollout(monkeypatch):
    """Make every rollout fail the test: a refusal must come before any simulation."""
    from blfdsc_jax.sim import rollout as R

    def run_flat(*a, **k):
        raise AssertionError("a rollout ran")

    monkeypatch.setattr(R, "run_flat", run_flat)


def test_the_manifest_records_every_file_a_sweep_wrote_with_its_sha256(reference):
    rec = json.loads((reference / "manifest.json").read_text())
    written = {os.path.relpath(os.path.join(r, f), reference) for r, _, fs in os.walk(reference) for f in fs} \
        - {"study.json", "manifest.json"}
    assert written == {"results.nc", "chunks/chunk_00000.npz", "chunks/chunk_00001.npz", "chunks/chunk_00002.npz"}
    assert rec["files"] == {rel: _sha256(reference / rel) for rel in written}


def test_force_never_deletes_a_png_of_yours_in_heatmaps(reference, tmp_path, capsys, monkeypatch):
    out = tmp_path / "sweep"
    shutil.copytree(reference, out)
    (out / "heatmaps").mkdir()
    (out / "heatmaps" / "mine.png").write_text("x")
    before = snapshot(out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, FORCE_ARGV + ["--out", str(out)])
    assert "holds 'heatmaps/mine.png', which blfdsc did not write" in msg, msg
    assert snapshot(out) == before


def test_force_never_deletes_a_figure_blfdsc_plot_drew(reference, tmp_path, capsys, monkeypatch):
    """`blfdsc plot` draws into a sweep's heatmaps/ by default; its figures are not recorded as the
    sweep's, so --force refuses them instead of deleting them."""
    out = tmp_path / "sweep"
    shutil.copytree(reference, out)
    assert main(["plot", str(out), "--x", "theta0", "--metric", "status", "--at", "k_zeta=7"]) == 0
    drawn = capsys.readouterr().out.strip()
    assert drawn == str(out / "heatmaps" / "status_vs_theta0_at_k_zeta=7.png")
    before = snapshot(out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, FORCE_ARGV + ["--out", str(out)])
    assert "holds 'heatmaps/status_vs_theta0_at_k_zeta=7.png', which blfdsc did not write" in msg, msg
    assert snapshot(out) == before


def _with_results_edited(reference, out, edit: bytes):
    """A copy of the reference sweep at ``out`` whose results.nc a user has appended ``edit`` to;
    (out, its snapshot)."""
    shutil.copytree(reference, out)
    with open(out / "results.nc", "ab") as fh:
        fh.write(edit)
    return out, snapshot(out)


def test_force_refuses_a_file_changed_since_blfdsc_wrote_it(reference, tmp_path, capsys, monkeypatch):
    out, before = _with_results_edited(reference, tmp_path / "sweep", b"my edit")
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, FORCE_ARGV + ["--out", str(out)])
    assert "holds 'results.nc', which changed since blfdsc wrote it" in msg, msg
    assert snapshot(out) == before


def test_force_deletes_exactly_the_recorded_files(reference, tmp_path):
    """A figure the sweep recorded goes with --force (and so does a killed write's temporary of a
    name the sweep writes); the new study then starts from an empty manifest."""
    out = tmp_path / "sweep"
    shutil.copytree(reference, out)
    (out / "heatmaps").mkdir()
    mf = outdir.Manifest(str(out), E.SWEEP_LAYOUT)
    mf.write(str(out / "heatmaps" / "status.png"), b"\x89PNG drawn by the sweep")
    (out / "heatmaps" / "blf_held.png.tmp4242").write_bytes(b"half a figure")
    assert outdir.claim(str(out), E.SWEEP_LAYOUT, {"config": {"horizon": 1.0}}, force=True) is True
    assert sorted(os.listdir(out)) == ["manifest.json", "study.json"]
    assert json.loads((out / "manifest.json").read_text())["files"] == {}


def test_a_directory_from_before_the_manifest_loses_only_the_names_a_sweep_writes(reference, tmp_path, capsys,
                                                                                  monkeypatch):
    """No manifest.json (an older blfdsc wrote it): --force deletes only results.nc, order.npy,
    chunks/chunk_NNNNN.npz and the default heatmaps of the directory's own axes; anything else is refused."""
    out = tmp_path / "old"
    shutil.copytree(reference, out)
    (out / "manifest.json").unlink(missing_ok=True)
    (out / "heatmaps").mkdir()
    for name in ("status.png", "blf_held.png", "mine.png"):
        (out / "heatmaps" / name).write_bytes(b"\x89PNG")
    before = snapshot(out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, FORCE_ARGV + ["--out", str(out)])
    assert "holds 'heatmaps/mine.png', which blfdsc did not write" in msg, msg
    assert snapshot(out) == before
    (out / "heatmaps" / "mine.png").unlink()
    (out / "heatmaps" / "status_vs_theta0.png").write_bytes(b"\x89PNG")  # a name only `blfdsc plot` gives
    with pytest.raises(outdir.OutDirError, match="holds 'heatmaps/status_vs_theta0.png'"):
        outdir.claim(str(out), E.SWEEP_LAYOUT, {"config": {"horizon": 1.0}}, force=True)
    (out / "heatmaps" / "status_vs_theta0.png").unlink()
    assert outdir.claim(str(out), E.SWEEP_LAYOUT, {"config": {"horizon": 1.0}}, force=True) is True
    assert sorted(os.listdir(out)) == ["manifest.json", "study.json"]


def test_resuming_a_directory_from_before_the_manifest_adopts_only_the_names_a_sweep_writes(reference, tmp_path):
    out = tmp_path / "old"
    shutil.copytree(reference, out)
    (out / "manifest.json").unlink(missing_ok=True)
    (out / "notes.txt").write_text("mine")
    assert outdir.claim(str(out), E.SWEEP_LAYOUT, json.loads((out / "study.json").read_text())) is False  # resume
    files = json.loads((out / "manifest.json").read_text())["files"]
    assert sorted(files) == ["chunks/chunk_00000.npz", "chunks/chunk_00001.npz", "chunks/chunk_00002.npz",
                             "results.nc"]
    assert files["results.nc"] == _sha256(out / "results.nc")


def test_frontier_force_never_deletes_a_png_of_yours_in_plots(tmp_path, capsys, monkeypatch):
    from blfdsc_jax.study import frontier as F

    out = tmp_path / "fr"
    outdir.claim(str(out), F.FRONTIER_LAYOUT, {"config": {"along": "theta0"}})  # another frontier's directory
    (out / "plots").mkdir()
    (out / "plots" / "notes.png").write_text("x")
    before = snapshot(out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, ["frontier", "--along", "k_zeta=1:2", "--horizon", "0.01", "--quiet", "--force",
                                  "--out", str(out)])
    assert "holds 'plots/notes.png', which blfdsc did not write" in msg, msg
    assert snapshot(out) == before


# ----------------------------------------------------------------------------- issue 23: --out that cannot be made

BAD_OUT = [
    (["sweep", *AXES, *FAST], "/proc/blfdsc_out", "--out: cannot create directory '/proc/blfdsc_out': "
                                                  "No such file or directory"),
    (["sweep", *AXES, *FAST], "/dev/null/x", "--out: cannot create directory '/dev/null/x': Not a directory"),
    (["frontier", "--along", "k_zeta=1:2", "--horizon", "0.01", "--quiet"], "/proc/fr",
     "--out: cannot create directory '/proc/fr': No such file or directory"),
]


@pytest.mark.parametrize("argv,out,msg", BAD_OUT, ids=["sweep-proc", "sweep-devnull", "frontier-proc"])
def test_an_output_directory_that_cannot_be_made_is_one_line(argv, out, msg, capsys, monkeypatch):
    _no_rollout(monkeypatch)
    assert one_line_error(capsys, [*argv, "--out", out]) == f"blfdsc: error: {msg}"


def test_an_output_directory_that_cannot_be_made_leaves_nothing(tmp_path, capsys, monkeypatch):
    """Under a file; or a name too long, after its parent was created: that parent is removed again."""
    (tmp_path / "file.txt").write_text("mine")
    _no_rollout(monkeypatch)
    for out, why in ((tmp_path / "file.txt" / "out", "Not a directory"),
                     (tmp_path / "new" / ("x" * 300), "File name too long")):
        msg = one_line_error(capsys, ["sweep", *AXES, *FAST, "--out", str(out)])
        assert msg == f"blfdsc: error: --out: cannot create directory {str(out)!r}: {why}", msg
        assert snapshot(tmp_path) == {"file.txt": b"mine"} and os.listdir(tmp_path) == ["file.txt"]


def test_plot_into_a_place_that_cannot_be_written_is_one_line(reference, tmp_path, capsys, monkeypatch):
    """Also the temporary name: the final name plus .tmp<pid>, as every other atomic write."""
    res = tmp_path / "r"
    res.mkdir()
    shutil.copy(reference / "results.nc", res / "results.nc")
    msg = one_line_error(capsys, ["plot", str(res), "--x", "theta0", "--metric", "status", "--out", "/proc/x.png"])
    assert msg.startswith("blfdsc: error: --out: cannot write in directory '/proc': "), msg  # tried before drawing
    assert sorted(os.listdir(res)) == ["results.nc"]
    real = os.replace

    def full_disk(a, b):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)  # a folder that takes files, and a write that fails
    target = tmp_path / "full.png"
    msg = one_line_error(capsys, ["plot", str(res), "--x", "theta0", "--metric", "status", "--out", str(target)])
    assert msg == f"blfdsc: error: --out: cannot write {str(target)!r}: No space left on device", msg
    assert sorted(os.listdir(tmp_path)) == ["r"]  # no temporary file left
    moves = []
    monkeypatch.setattr(os, "replace", lambda a, b: (moves.append((str(a), str(b))), real(a, b))[1])
    target = tmp_path / "x.png"
    assert main(["plot", str(res), "--x", "theta0", "--metric", "status", "--out", str(target)]) == 0
    assert moves == [(f"{target}.tmp{os.getpid()}", str(target))], moves


def test_a_read_only_directory_as_a_user_who_cannot_write_it(reference):
    """The tests run as root, who may write anywhere: a subprocess drops to the user nobody
    (os.setuid) after a first run as root has imported every module the command needs (the venv's
    interpreter lives where nobody may not read), then writes into a root-owned 0555 directory."""
    base = tempfile.mkdtemp(prefix="blfdsc-ro-")
    try:
        os.chmod(base, 0o755)
        ro = os.path.join(base, "ro")
        os.mkdir(ro)
        shutil.copy(reference / "results.nc", os.path.join(base, "results.nc"))
        os.chmod(os.path.join(base, "results.nc"), 0o644)
        os.chmod(ro, 0o555)
        plot = ["plot", os.path.join(base, "results.nc"), "--x", "theta0", "--metric", "status", "--out"]
        sweep, frontier = ["sweep", *AXES, *FAST, "--out"], ["frontier", "--along", "k_zeta=1:2", "--horizon", "0.01",
                                                              "--quiet", "--out"]
        warm = [sweep + ["/proc/w"], frontier + ["/proc/w"], plot + ["/proc/w.png"]]
        cases = [sweep + [ro], sweep + [os.path.join(ro, "sub")], frontier + [os.path.join(ro, "fr")],
                 plot + [os.path.join(ro, "x.png")]]
        script = (
            "import contextlib, io, json, os, sys\n"
            "from blfdsc_jax.cli import main\n"
            "def run(argv):\n"
            "    err = io.StringIO()\n"
            "    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):\n"
            "        code = main(argv)\n"
            "    return [code, err.getvalue()]\n"
            "warm, cases = json.loads(sys.argv[1])\n"
            "for argv in warm:\n"
            "    assert run(argv)[0] == 2\n"
            "os.setgroups([]); os.setgid(65534); os.setuid(65534)\n"
            "assert os.getuid() == 65534\n"
            "print(json.dumps([run(argv) for argv in cases]))\n")
        proc = subprocess.run([sys.executable, "-c", script, json.dumps([warm, cases])], env=SUB_ENV, cwd=REPO,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        got = json.loads(proc.stdout.strip().splitlines()[-1])
        want = [f"--out: cannot write in directory {ro!r}: Permission denied",
                f"--out: cannot create directory {os.path.join(ro, 'sub')!r}: Permission denied",
                f"--out: cannot create directory {os.path.join(ro, 'fr')!r}: Permission denied",
                f"--out: cannot write in directory {ro!r}: Permission denied"]
        for (code, err), msg in zip(got, want):
            assert code == 2 and err.strip().splitlines() == [f"blfdsc: error: {msg}"], (err, msg)
        assert os.listdir(ro) == []
    finally:
        os.chmod(os.path.join(base, "ro"), 0o755)
        shutil.rmtree(base)


# ----------------------------------------------------------------------------- issue 23: what plot reads and writes

def _results_copy(reference, tmp_path):
    res = tmp_path / "r"
    shutil.copytree(reference, res)
    return res


@pytest.mark.parametrize("name,what", [("study.json", "a sweep's study record (study.json)"),
                                       ("manifest.json", "the record of the files blfdsc wrote there (manifest.json)"),
                                       ("chunks/chunk_00000.npz", "a chunk of a sweep's results"),
                                       ("notes.txt", "not a NetCDF file")])
def test_plot_on_a_file_that_is_not_results_says_what_it_is(reference, tmp_path, capsys, name, what):
    res = _results_copy(reference, tmp_path)
    (res / "notes.txt").write_text("my notes")
    before = snapshot(res)
    msg = one_line_error(capsys, ["plot", str(res / name), "--x", "theta0", "--metric", "status"])
    assert msg == (f"blfdsc: error: RESULTS: {str(res / name)!r} is {what}; plot draws a sweep's results.nc (or "
                   "its output directory) or a frontier's frontier.nc (or its output directory)"), msg
    assert snapshot(res) == before


def _fake_frontier(out):
    """A frontier's directory over theta0 (3 cells), from a made-up scan: no rollout."""
    from blfdsc_jax.sim.config import STATUS
    from blfdsc_jax.study import frontier as F

    st = S.Study(name="fr", horizon=0.01)
    st.axes = [S.parse_axis("theta0", "0,0.3,0.6")]
    fs = F.FrontierSpec(along="k_zeta", lo=1.0, hi=3.0, study=st, scan=3)
    plan = F.plan_frontier(fs)
    state = F.State(plan.n_cells, plan.scan_values)
    state.scan_holds = np.array([[0, 1, 1], [0, 0, 1], [1, 1, 1]], bool)
    state.scan_known = np.ones((3, 3), bool)
    state.scan_status = np.where(state.scan_holds, 0, STATUS.index("filter_escaped")).astype(np.int32)
    (state.cell, state.crossing, state.lo, state.hi, state.holds_lo, state.status_lo, state.status_hi,
     state.resolved) = F.brackets_from_scan(state.scan_holds, state.scan_known, state.scan_status, plan.scan_values)
    state.scanned = True
    outdir.claim(str(out), F.FRONTIER_LAYOUT, {"config": fs.config_json()})
    outdir.Manifest(str(out), F.FRONTIER_LAYOUT).write(  # recorded, as a frontier writes it
        str(out / "frontier.nc"), bytes(F.frontier_dataset(fs, plan, state).to_netcdf(engine="scipy",
                                                                                     format="NETCDF3_64BIT")))
    return out


def test_plot_draws_a_frontier(tmp_path, capsys):
    out = _fake_frontier(tmp_path / "fr")
    assert main(["plot", str(out)]) == 0
    drawn = capsys.readouterr().out.strip()
    assert drawn == str(out / "plots" / "frontier_k_zeta.png")
    assert (out / "plots" / "frontier_k_zeta.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(out / "frontier.nc"), "--out", str(tmp_path / "f.svg")]) == 0
    assert b"<svg" in (tmp_path / "f.svg").read_bytes()[:2000]
    msg = one_line_error(capsys, ["plot", str(out), "--x", "theta0", "--metric", "status"])
    assert "a frontier's plot shows its own axes" in msg, msg


@pytest.mark.parametrize("ext,magic", [("pdf", b"%PDF"), ("svg", b"<?xml"), ("png", b"\x89PNG"), ("PDF", b"%PDF")])
def test_plot_writes_the_format_its_extension_names(reference, tmp_path, capsys, ext, magic):
    res = _results_copy(reference, tmp_path)
    out = tmp_path / f"line.{ext}"
    assert main(["plot", str(res), "--x", "theta0", "--metric", "rms_position_error", "--out", str(out)]) == 0
    assert out.read_bytes()[:len(magic)] == magic


def test_plot_refuses_an_extension_it_cannot_write(reference, tmp_path, capsys):
    res = _results_copy(reference, tmp_path)
    for name in ("line.jpg", "line"):
        msg = one_line_error(capsys, ["plot", str(res), "--x", "theta0", "--metric", "status",
                                      "--out", str(tmp_path / name)])
        assert msg == (f"blfdsc: error: --out: {str(tmp_path / name)!r} must end in .png, .pdf or .svg "
                       "(the figure's format)"), msg
    assert sorted(os.listdir(tmp_path)) == ["r"]


# ----------------------------------------------------------------------------- issue 23, second round

def _resume_report(out, st):
    report = E.RunReport()
    bj.run_study(st, str(out), progress=False, heatmaps=False, report=report)
    return report


def test_a_resume_compares_the_axes_by_their_values_not_their_spelling(reference, tmp_path, capsys):
    """0:1.4:6 and 0.0:1.4:6, the API's [0.0, 0.6] and the CLI's 0,0.6 are one grid: the directory
    is resumed (every chunk reused), not refused as "a different study"."""
    out = tmp_path / "resume"
    shutil.copytree(reference, out)
    assert main(["sweep", "--axis", "k_zeta=4.0:10.00:3", "--axis", "theta0=0.0,0.60", *FAST, "--out", str(out)]) == 0
    assert "3 reused" in capsys.readouterr().out
    st = study()
    st.axes = [S.parse_axis("k_zeta", [4.0, 7.0, 10.0]), S.parse_axis("theta0", [0.0, 0.6])]  # the API's lists
    report = _resume_report(out, st)
    assert (report.reused, report.computed) == (3, 0)
    xr.testing.assert_equal(load(out), load(reference))  # the numbers (the attributes keep the axes as written)
    st.axes[1] = S.parse_axis("theta0", [0.0, 0.7])  # other values: another study
    with pytest.raises(bj.StudyError, match=r"holds a different study \(axes\.theta0\.values \[0, 0\.6\] there, "
                                            r"\[0, 0\.7\] here\)"):
        _resume_report(out, st)


def test_an_api_refusal_names_force_true_and_the_cli_names_force(reference, tmp_path, capsys):
    out = tmp_path / "other"
    shutil.copytree(reference, out)
    st = study(horizon=0.03)
    with pytest.raises(bj.StudyError) as e:
        bj.run_study(st, str(out), progress=False, heatmaps=False)
    assert str(e.value).endswith("use force=True to replace it or choose another output directory"), str(e.value)
    assert "--force" not in str(e.value) and "--out" not in str(e.value)
    (out / "notes.txt").write_text("mine")
    with pytest.raises(bj.StudyError, match=r"which blfdsc did not write; force=True removes only the files a sweep "
                                            r"recorded in manifest.json: move it away or choose another output "
                                            r"directory$"):
        bj.run_study(st, str(out), force=True, progress=False, heatmaps=False)
    msg = one_line_error(capsys, ["sweep", *AXES, "--horizon", "0.03", "--chunk", "2", "--quiet", "--out", str(out)])
    assert msg.endswith("use --force to replace it or choose another --out"), msg


def test_a_resume_with_another_chunk_reuses_the_chunks_where_results_do_not_depend_on_it(reference, tmp_path, capsys):
    """Fixed-step RK4 (and the stiff scheme) step each lane on its own: a resume with --chunk 3 runs
    with the directory's chunk of 2, reusing its two finished chunks, and gives the same dataset."""
    out = tmp_path / "resume"
    shutil.copytree(reference, out)
    for f in ("results.nc", "chunks/chunk_00002.npz"):  # an interrupted run: chunk 3 of 3 not done
        (out / f).unlink()
    assert main(["sweep", *AXES, "--horizon", "0.02", "--chunk", "3", "--out", str(out)]) == 0
    o, e = capsys.readouterr()
    assert "chunks of 2 lanes" in e.splitlines()[0], e
    assert "note: resuming with the directory's chunk of 2 lanes, not 3" in e, e
    assert "chunks: 1 computed (0 of them recomputed: damaged, unreadable or from other code), 2 reused" in o, o
    xr.testing.assert_identical(load(out), load(reference))  # attributes too: the study as run, with chunk 2


def test_a_resume_with_another_chunk_is_refused_where_results_depend_on_it(tmp_path, capsys, monkeypatch):
    """RK4 dt = auto steps a chunk's lanes on one time grid: another chunk would be other numbers."""
    st = study()
    st.dt = "auto"
    out = tmp_path / "auto"
    E.claim_out_dir(st, str(out), False)  # a directory of that study (no rollout needed to be refused)
    before = snapshot(out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, ["sweep", *AXES, "--dt", "auto", "--horizon", "0.02", "--chunk", "3", "--out",
                                  str(out)])
    assert msg == (f"blfdsc: error: output directory {str(out)!r} holds a different study (chunk 2 there, 3 here: "
                   "with RK4 dt = auto the lanes of a chunk share one time grid, so the results depend on the chunk; "
                   "resume with chunk 2); use --force to replace it or choose another --out"), msg
    assert snapshot(out) == before


def test_which_settings_make_the_chunk_matter():
    def config(**kw):
        st = study()
        for k, v in kw.items():
            setattr(st, k, v)
        return st.config_json()

    for kw in ({}, {"scheme": "stiff"}, {"scheme": "stiff", "dt": 1e-3}):  # each lane steps on its own
        assert S.resume_difference(config(chunk=2, **kw), config(chunk=5, **kw)) is None, kw
    auto = S.resume_difference(config(chunk=2, dt="auto"), config(chunk=5, dt="auto"))
    assert auto.startswith("chunk 2 there, 5 here: with RK4 dt = auto"), auto
    assert S.resume_difference(config(chunk=6, dt="auto"), config(chunk=1024, dt="auto")) is None  # both the whole grid


def test_a_frontier_resume_keeps_the_directorys_chunk(tmp_path):
    from blfdsc_jax.study import frontier as F

    out = _fake_frontier(tmp_path / "fr")  # chunk 1024 (the default), fixed-step RK4
    fs = F.FrontierSpec(along="k_zeta", lo=1.0, hi=3.0, study=S.Study(name="fr", horizon=0.01, chunk=8), scan=3)
    fs.study.axes = [S.parse_axis("theta0", [0.0, 0.3, 0.6])]  # the same grid, written as a list
    assert F.claim_frontier(fs, str(out)).study.chunk == 1024 and fs.study.chunk == 8
    fs.study.dt = "auto"
    with pytest.raises(bj.StudyError, match=r"different frontier \(study\.dt 2.5e-05 there, auto here"):
        F.claim_frontier(fs, str(out))


def test_a_refused_directory_is_said_before_anything_else(reference, tmp_path, capsys, monkeypatch):
    """Without --quiet too: the refusal is the only line (before: the sweep's header line first)."""
    out = tmp_path / "other"
    shutil.copytree(reference, out)
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, ["sweep", *AXES, "--horizon", "0.03", "--chunk", "2", "--out", str(out)])
    assert "holds a different study (horizon 0.02 there, 0.03 here)" in msg, msg
    fr = _fake_frontier(tmp_path / "fr")
    msg = one_line_error(capsys, ["frontier", "--along", "k_zeta=1:2", "--axis", "theta0=0,0.3,0.6",
                                  "--horizon", "0.01", "--scan", "3", "--out", str(fr)])
    assert "holds a different frontier (hi 3 there, 2 here)" in msg, msg


def test_a_resume_never_writes_over_a_results_nc_you_edited(reference, tmp_path, capsys, monkeypatch):
    """results.nc is rewritten by every resume: only while it is the file blfdsc recorded."""
    out, before = _with_results_edited(reference, tmp_path / "edited", b"my annotation")
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, ["sweep", *AXES, *FAST, "--out", str(out)])
    assert msg == (f"blfdsc: error: output directory {str(out)!r} holds 'results.nc', which changed since blfdsc wrote "
                   "it (its sha256 is not the one in manifest.json), so it counts as yours; a resume writes it again, "
                   "and blfdsc writes only over the files it recorded in manifest.json: move it away or choose "
                   "another --out"), msg
    assert snapshot(out) == before
    (out / "results.nc").unlink()  # moved away: the resume writes it again
    monkeypatch.undo()
    assert main(["sweep", *AXES, *FAST, "--out", str(out)]) == 0
    xr.testing.assert_identical(load(out), load(reference))


def test_a_heatmap_a_resume_would_draw_over_is_kept(reference, tmp_path, capsys):
    """Also at write time: a figure blfdsc plot drew under a name the sweep draws is not replaced."""
    out = tmp_path / "drawn"
    shutil.copytree(reference, out)
    (out / "heatmaps").mkdir()
    (out / "heatmaps" / "status.png").write_bytes(b"\x89PNG mine")
    msg = one_line_error(capsys, ["sweep", *AXES, *FAST, "--out", str(out)])
    assert "holds 'heatmaps/status.png', which blfdsc did not write; a resume writes it again" in msg, msg
    assert (out / "heatmaps" / "status.png").read_bytes() == b"\x89PNG mine"


def test_an_out_dir_root_may_not_write_in_is_one_line(capsys, monkeypatch):
    """The tests run as root: os.access says /proc is writable, yet no file can be made there; the
    directory is tried by creating a file (before: the sweep went on to say /proc holds '1/')."""
    _no_rollout(monkeypatch)
    msg = one_line_error(capsys, ["sweep", *AXES, *FAST, "--out", "/proc"])
    assert msg.startswith("blfdsc: error: --out: cannot write in directory '/proc': "), msg
    assert msg.split(": ")[-1] in ("No such file or directory", "Permission denied"), msg
