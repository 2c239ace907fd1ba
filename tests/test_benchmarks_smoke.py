"""Smoke test of the benchmark suite: `benchmarks/run.py --quick` runs and writes its three outputs.

No timed assertions: only that the JSON has the expected structure and that what was measured is a
positive, finite number.  Takes about 1.5-2 minutes (one subprocess per rollout configuration).
"""

import json
import math
import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = os.path.join(REPO, "benchmarks", "run.py")


def _positive(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0


# The whole module is slow (one quick benchmark run, ~100 s on 2 cores): python -m pytest -m slow
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    env = {k: v for k, v in os.environ.items() if k != "BLFDSC_BENCH_PINNED"}
    cp = subprocess.run([sys.executable, RUN, "--quick", "--out", str(out)], capture_output=True, text=True,
                        timeout=600, cwd=REPO, env=env)
    assert cp.returncode == 0, cp.stderr[-4000:]
    with open(out / "benchmarks.json") as fh:
        data = json.load(fh)
    return out, data, cp


def test_outputs_written(quick):
    out, data, cp = quick
    assert (out / "benchmarks.md").stat().st_size > 0
    assert (out / "throughput.png").stat().st_size > 0
    assert "| dtype | batch |" in cp.stdout  # the markdown table also goes to stdout
    assert "lane-steps/s" in (out / "benchmarks.md").read_text()


def test_machine_and_versions(quick):
    _, data, _ = quick
    for key in ("plan", "machine", "versions", "env", "rollout", "ceiling", "accuracy", "peers", "summary",
                "comparison", "section_wall_s", "wall_s"):
        assert key in data, key
    assert data["plan"]["mode"] == "quick"
    assert data["machine"]["cores_used"] >= 1
    assert data["versions"]["jax"] != "not installed"
    assert "XLA_FLAGS" in data["env"]


def test_rollout_measurements(quick):
    _, data, _ = quick
    rs = data["rollout"]
    assert {r["dtype"] for r in rs} == {"float64", "float32"}
    for r in rs:
        assert "error" not in r, r
        for key in ("lane_steps_per_s", "run_best_s", "steps", "B", "ru_maxrss_process_kib"):
            assert _positive(r[key]), (key, r[key])
        assert _positive(r["compile_s"]["advance_compile"]) and _positive(r["compile_s"]["init_compile"])
        assert r["lane_steps"] == r["B"] * r["steps"]
        assert r["all_finite"]
    chk = data["summary"]["checks"]["steps"]
    assert len(chk["compile_s"]) == 2 and all(_positive(v) for v in chk["compile_s"].values())
    assert all(_positive(v) for v in chk["peak_rss_kib"].values())
    assert _positive(data["summary"]["peak"]["float64"]["lane_steps_per_s"])
    assert all(_positive(v) for v in data["summary"]["f32_speedup"].values())


def test_ceiling_accuracy_and_peers(quick):
    _, data, _ = quick
    assert all(_positive(c["rhs_lane_evals_per_s"]) for c in data["ceiling"])
    assert all(_positive(v) for v in data["summary"]["integrator_efficiency"].values())
    acc = data["accuracy"]
    assert acc["reference"]["finite"]
    for d in ("float64", "float32"):
        e = acc["project"][d]["err"]
        assert isinstance(e, float) and math.isfinite(e) and e >= 0
    peers = data["peers"]
    for name in ("numpy", "scipy", "numbalsoda", "diffrax"):
        assert name in peers and "error" not in peers[name], (name, peers.get(name))
    assert all(_positive(r["lane_steps_per_s"]) for r in peers["numpy"]["runs"])
    assert peers["numpy"]["rhs_max_rel_diff_vs_jax"] < 1e-10  # the NumPy transcription is the same model
    for meth in ("LSODA", "Radau"):
        e = peers["scipy"]["methods"][meth]["matched_float64"]["entry"]
        assert _positive(e["wall_s_per_lane"]) and e["ok"]
    dx = peers["diffrax"]
    if "skipped" not in dx:
        assert _positive(dx["rk4"]["lane_steps_per_s"])
        assert dx["tsit5"]["throughput"] and all(_positive(t["s_per_lane"]) for t in dx["tsit5"]["throughput"])
    nb = peers["numbalsoda"]
    if "skipped" not in nb:  # installed: checked itself, then one row per accuracy tier at least
        assert nb["self_check"]["final_max_rel_diff"] <= nb["self_check"]["final_tol"]
        assert _positive(nb["rhs"]["ns_per_eval"])
        assert all(_positive(e["wall_s_per_lane"]) and e["nfev_per_lane"] > 0 for e in nb["ladder"])
        assert sum(r["method"].startswith("numbalsoda") for r in data["comparison"]) >= 2
    rows = data["comparison"]
    assert rows and all("x_peak" in r for r in rows)
    assert "error" not in data["breakdown"], data["breakdown"]


def test_both_cores_and_dt_auto_rows(quick):
    _, data, cp = quick
    modes = data["summary"]["modes"]
    assert {(m["dt"], m["devices"]) for m in modes} == {("fixed", 1), ("fixed", 2), ("auto", 2)}
    for m in modes:
        assert _positive(m["lane_steps_per_s"]) and _positive(m["s_per_10s_rollout"]) and m["resolved"], m
    assert "## 0. Both cores and fewer steps" in cp.stdout


def test_package_entry_point_and_lazy_imports():
    """`python -m benchmarks` is the same command line; importing the suite pulls in no NumPy / JAX
    (the driver must pin itself and set the thread environment before they load)."""
    cp = subprocess.run([sys.executable, "-m", "benchmarks", "--help"], capture_output=True, text=True, timeout=120,
                        cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    for opt in ("--quick", "--out", "--cores", "--no-peers"):
        assert opt in cp.stdout, opt
    code = ("import sys, benchmarks.suite; "
            "sys.exit(sorted(m for m in ('numpy', 'jax', 'blfdsc_jax') if m in sys.modules) or 0)")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]


def test_observation_bench_times_its_three_evaluations():
    """`python benchmarks/observation_bench.py` (docs/design-notes.md cites it for the sampling's floor) runs as a
    script and prints a positive time per lane for each evaluation; bad sizes are refused."""
    script = os.path.join(REPO, "benchmarks", "observation_bench.py")
    cp = subprocess.run([sys.executable, script, "--lanes", "8", "--repeat", "1", "--parts",
                         "observation,vector_field,reference"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    for name in ("observation", "vector_field", "reference"):
        (line,) = [ln for ln in cp.stdout.splitlines() if ln.split()[:1] == [name]]
        assert float(line.split()[1]) > 0, line
    cp = subprocess.run([sys.executable, script, "--lanes", "0"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert cp.returncode == 2 and "--lanes" in cp.stderr
    cp = subprocess.run([sys.executable, script, "--parts", "jacobian"], capture_output=True, text=True, timeout=120,
                        cwd=REPO)
    assert cp.returncode == 2 and "--parts" in cp.stderr


@pytest.mark.slow  # the step's programs (a whole Rodas5P step compiles for ~20 s)
def test_observation_bench_times_the_parts_of_a_stiff_step():
    """Every part of ``observation_bench.py``, the stiff step's included, prints a positive time."""
    script = os.path.join(REPO, "benchmarks", "observation_bench.py")
    cp = subprocess.run([sys.executable, script, "--lanes", "8", "--repeat", "1"], capture_output=True, text=True,
                        timeout=600, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    for name in ("rates", "derivatives", "factor+solve", "rodas5p step"):
        (line,) = [ln for ln in cp.stdout.splitlines() if ln.strip().startswith(name + " ")]
        assert float(line.split()[-4]) > 0, line  # "NAME  T ns per lane"


@pytest.mark.slow  # three programs of 2x2 lanes of their own
def test_located_bench_reports_its_three_rows(tmp_path):
    """`python benchmarks/located_bench.py` (benchmarks/README.md cites it for what the located
    constants cost) runs as a script and reports each row and the ratio; bad sizes are refused."""
    script = os.path.join(REPO, "benchmarks", "located_bench.py")
    out = tmp_path / "located.json"
    cp = subprocess.run([sys.executable, script, "--lanes-k", "2", "--lanes-theta", "2", "--horizon", "0.2",
                         "--repeat", "1", "--json", str(out)], capture_output=True, text=True, timeout=900, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    rows = json.loads(out.read_text())["rows"]
    assert set(rows) == {"stiff", "stiff rtol 1e-5", "rk4 auto"} and all(r["ms_per_rollout"] > 0 for r in rows.values())
    cp = subprocess.run([sys.executable, script, "--repeat", "0"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert cp.returncode == 2 and "--repeat" in cp.stderr


def test_numbalsoda_peer_checks_itself_then_times():
    """`python benchmarks/peer_numbalsoda.py` (the numba + numbalsoda peer; README cites its numbers):
    numba and numbalsoda are installed (the `bench` extra; numbalsoda needs gfortran to build), the
    port agrees with tests/reference_impl.py, and a short paper case is timed at two tolerances; bad
    input is refused.  Fails, rather than skips, if the peer is missing."""
    script = os.path.join(REPO, "benchmarks", "peer_numbalsoda.py")
    cp = subprocess.run([sys.executable, script, "--horizon", "0.5", "--tols", "1e-6,1e-10", "--repeat", "1"],
                        capture_output=True, text=True, timeout=300, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    (check,) = [ln for ln in cp.stdout.splitlines() if ln.startswith("self-check: ")]
    assert "RHS max rel diff" in check and "final state over 0.5 s" in check
    rows = [ln.split() for ln in cp.stdout.splitlines() if ln.startswith("tol ")]
    assert [r[1] for r in rows] == ["1e-06:", "1e-10:"] and all(float(r[2]) > 0 for r in rows)
    assert len([ln for ln in cp.stdout.splitlines() if ln.startswith("tier <= ")]) == 2
    (rhs,) = [ln for ln in cp.stdout.splitlines() if ln.startswith("rhs: ")]
    assert float(rhs.split()[1]) > 0
    cp = subprocess.run([sys.executable, script, "--tols", "2"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert cp.returncode == 2 and "--tols" in cp.stderr


@pytest.mark.slow  # the stiff scheme's 8-lane programs, in this process and in two workers
def test_cluster_bench_reports_both_settings(tmp_path):
    """`python benchmarks/cluster_bench.py` (benchmarks/README.md, "Dask cluster") runs as a script
    at a smoke size and reports, for both settings, in-process and local:2 wall and CPU seconds and
    the cluster's speed, with the workers' busy seconds; bad sizes are refused."""
    script = os.path.join(REPO, "benchmarks", "cluster_bench.py")
    out = tmp_path / "cluster.json"
    cp = subprocess.run([sys.executable, script, "--k", "2", "--theta", "4", "--horizon", "0.05", "--chunk", "4",
                         "--repeat", "1", "--json", str(out)], capture_output=True, text=True, timeout=900, cwd=REPO)
    assert cp.returncode == 0, cp.stderr[-2000:]
    res = json.loads(out.read_text())
    for setting in ("end_to_end", "steady"):
        r = res[setting]
        assert _positive(r["cluster_speed"]) and all(_positive(r[m]["wall_s"]) and _positive(r[m]["cpu_s"])
                                                     for m in ("in-process", "local:2"))
    assert res["steady"]["local:2"]["tasks"] == 2 and len(res["steady"]["local:2"]["worker_busy_s"]) >= 1
    cp = subprocess.run([sys.executable, script, "--chunk", "0"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert cp.returncode == 2 and "--chunk" in cp.stderr
