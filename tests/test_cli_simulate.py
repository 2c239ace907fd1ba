"""`blfdsc simulate`: JSON contract, plots, and every bad input of the issue (exit 2, one line)."""

import json
import os
import subprocess
import sys

import pytest

from blfdsc_jax.cli import main

FAST = ["--scheme", "rk4", "--horizon", "0.05", "--dt", "2.5e-5"]
"""simulate's default is the stiff scheme; these tests run the suite's single-lane RK4 programs."""
RK4 = ["--scheme", "rk4"]


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_simulate_json_contract(capsys):
    code, out, err = run_cli(capsys, "simulate", "--json", *FAST)
    assert code == 0
    obj = json.loads(out)  # exactly one JSON object
    for key in ("final_position_error", "rms_position_error", "max_abs_pitch", "max_abs_e_theta", "e_theta0",
                "barrier_ratio", "min_T_zd", "max_norm_T_d", "finite", "t_nonfinite", "filter_escaped",
                "t_filter_escaped", "numerically_resolved", "status", "k_req", "conditions_margin"):
        assert key in obj, key
    assert set(obj["final_state"]) == {"zeta", "zeta_dot", "e_f", "eta", "eta_dot", "eta_c", "eta_c_dot"}
    assert all(len(v) == 3 for v in obj["final_state"].values())
    assert obj["finite"] is True and obj["t_nonfinite"] is None and obj["status"] == "ok"
    assert abs(obj["e_theta0"] - 0.58) < 0.005


def test_simulate_set_and_summary(capsys):
    """The summary says what was run: the settings, and the parameters that differ from the preset
    (a --set equal to the preset's value is not a difference; K_eta=a,b,c is one run, per axis)."""
    code, out, err = run_cli(capsys, "simulate", *FAST, "--set", "K_eta=15,20,25", "--set", "theta0=0.4",
                             "--set", "k_zeta=10", "--set", "A_eta=60,60,60")
    assert code == 0
    assert "numerically resolved" in out and "k_req" in out
    lines = out.splitlines()
    assert lines[0] == ("BLF-DSC closed loop: preset paper with K_eta = (15, 20, 25), A_eta = 60, theta0 = 0.4, "
                        "reference involute")
    settings = next(line for line in lines if line.strip().startswith("settings"))
    assert "reference involute" in settings and "horizon 0.05 s" in settings and "dt 2.5e-05 s" in settings
    assert "2000 RK4 steps" in settings and "float64" in settings
    params = next(line for line in lines if line.strip().startswith("parameters"))
    assert params.split(None, 1)[1] == "K_eta = (15, 20, 25), A_eta = 60, theta0 = 0.4 (the others as preset paper)"
    assert "run ended                     at the horizon, t = 0.05 s" in out
    assert "up to t =" not in out  # no event: no qualifier
    located = next(line for line in lines if line.strip().startswith("constants located"))
    assert located.split()[2] in ("yes", "NO") and "largest error estimate" in located
    if located.split()[2] == "NO":  # no verdict on (46)-(48) from constants that were not located
        assert "hold: unknown (constants not located)" in out


def test_simulate_summary_without_overrides(capsys):
    code, out, err = run_cli(capsys, "simulate", *FAST, "--preset", "level")
    assert code == 0
    assert out.splitlines()[0] == "BLF-DSC closed loop: preset level, reference involute"
    assert "parameters                    all as preset level" in out


def test_simulate_plots(tmp_path, capsys):
    code, out, err = run_cli(capsys, "simulate", *FAST, "--plot", str(tmp_path / "figs"))
    assert code == 0
    names = sorted(os.listdir(tmp_path / "figs"))
    assert names == ["fig2a_position.png", "fig2b_attitude.png", "fig3a_filter.png", "fig3b_filter_error.png"]
    for n in names:
        with open(tmp_path / "figs" / n, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


ESCAPE = ["--reference", "involute_printed", "--set", "theta0=0", *FAST]
"""A run whose filter (11) escapes at t ≈ 0.0228 s (the printed y_d has ẏ_d(0) = −5; test_rollout.py)."""


@pytest.fixture
def figure_spy(monkeypatch):
    """Every figure simulate saves, kept open for inspection (and still written), and the arguments
    simulation_figures got."""
    from blfdsc_jax.study import figures

    saved, calls = {}, []
    real_figures = figures.simulation_figures

    def save(fig, path, dpi=130):
        saved[os.path.basename(path)] = fig
        fig.savefig(path, dpi=40)
        return path

    def spy(res, signals, out_dir, title="", event=None):
        calls.append(dict(res=res, title=title, event=event))
        return real_figures(res, signals, out_dir, title=title, event=event)

    monkeypatch.setattr(figures, "save_png", save)
    monkeypatch.setattr(figures, "simulation_figures", spy)
    yield saved, calls
    import matplotlib.pyplot as plt

    for fig in saved.values():
        plt.close(fig)


def _title(fig):
    return " ".join(fig.axes[0].get_title().split())  # long titles are wrapped


def _balanced_lines(title):
    """Whether each line of a wrapped title keeps its parentheses together."""
    return [line.count("(") == line.count(")") for line in title.splitlines()]


def test_the_figures_say_how_the_run_was_integrated():
    """Issue 23: Figs. 2-3 lacked horizon, scheme, step and dtype (the stiff scheme: its tolerances)."""
    from blfdsc_jax.sim.config import make_config
    from blfdsc_jax.study.figures import run_settings

    assert run_settings(make_config(horizon=0.05, dt=2.5e-5)) == "horizon 0.05 s, RK4 dt 2.5e-05 s, float64"
    assert run_settings(make_config(horizon=2, dt="auto", dtype="float32")).startswith("horizon 2 s, RK4 dt auto <= ")
    stiff = run_settings(make_config(horizon=10, scheme="stiff", dt="auto", rtol=1e-6))
    assert stiff.startswith("horizon 10 s, rodas5p, adaptive steps <= ") and "rtol 1e-06" in stiff
    assert stiff.endswith(", float64")


def _vertical_lines(ax):
    return [float(line.get_xdata()[0]) for line in ax.get_lines()
            if len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1]]


def test_first_event_ends_the_summary_and_is_marked_in_the_figures(capsys, tmp_path, figure_spy):
    """A run that ends at an event says so (the metrics are up to then, not "blf held: yes" over the
    horizon), and every time axis of the figures marks the event at its time."""
    saved, calls = figure_spy
    code, out, err = run_cli(capsys, "simulate", *ESCAPE, "--plot", str(tmp_path / "figs"))
    assert code == 0
    res = calls[0]["res"]
    t_esc = float(res["t_filter_escaped"])
    assert 0.0 < t_esc < 0.05
    assert calls[0]["event"] == ("filter (11) escaped", t_esc)
    assert calls[0]["title"] == "preset paper with theta0 = 0, reference involute_printed"
    ended = next(line for line in out.splitlines() if line.strip().startswith("run ended"))
    assert f"filter (11) escaped at t = {t_esc:.4g} s; every metric below is up to then" in ended
    assert f"(blf held up to t = {t_esc:.4g} s: yes)" in out
    assert "status                        filter_escaped" in out
    for name in ("fig2b_attitude.png", "fig3a_filter.png", "fig3b_filter_error.png"):
        fig = saved[name]
        for ax in fig.axes:
            assert _vertical_lines(ax) == [t_esc], name
            assert ax.get_xlim() == (0.0, 0.05), name  # the time axis spans the horizon
        assert _title(fig).endswith("preset paper with theta0 = 0, reference involute_printed; horizon 0.05 s, "
                                    "RK4 dt 2.5e-05 s, float64"), name
        texts = [t.get_text() for ax in fig.axes for t in ax.texts]
        assert f"filter (11) escaped, t = {t_esc:.4g} s" in texts, name
    legend = [t.get_text() for t in saved["fig2a_position.png"].axes[0].get_legend().get_texts()]
    assert f"filter (11) escaped, t = {t_esc:.4g} s" in legend


def test_run_without_event_has_no_marks_and_titles_with_overrides(capsys, tmp_path, figure_spy):
    saved, calls = figure_spy
    code, out, err = run_cli(capsys, "simulate", *FAST, "--set", "K_eta=15,20,25", "--plot", str(tmp_path / "f"))
    assert code == 0
    assert calls[0]["event"] is None
    for name, fig in saved.items():
        # issue 23: titled with what was run, the settings too (horizon, scheme, step, dtype)
        assert _title(fig).endswith("preset paper with K_eta = (15, 20, 25), reference involute; horizon 0.05 s, "
                                    "RK4 dt 2.5e-05 s, float64"), name
        assert all(_balanced_lines(fig.axes[0].get_title())), name
        if name != "fig2a_position.png":
            assert all(_vertical_lines(ax) == [] for ax in fig.axes), name


def test_first_event_json(capsys, tmp_path):
    # --plot: the recorded program of the figures test above (one compile for both)
    code, out, err = run_cli(capsys, "simulate", *ESCAPE, "--json", "--plot", str(tmp_path))
    obj = json.loads(out)
    assert obj["status"] == "filter_escaped"
    assert obj["first_event"] == {"event": "filter_escaped", "t": obj["t_filter_escaped"]}
    # the library freezes every metric, the final state included, at the event
    assert obj["t_end"] <= obj["t_filter_escaped"] < 0.05
    assert obj["config"]["changed"] == {"theta0": 0.0}
    code, out, err = run_cli(capsys, "simulate", *FAST, "--json")
    assert json.loads(out)["first_event"] is None and json.loads(out)["config"]["changed"] == {}


def test_first_event_is_the_earliest_and_a_blow_up_at_an_escape_is_the_escape():
    from blfdsc_jax.cli.simulate import first_event

    inf = float("inf")

    def times(escape, breach, nonfinite):
        return {"t_filter_escaped": escape, "t_barrier_breached": breach, "t_nonfinite": nonfinite}

    assert first_event(times(inf, inf, inf)) is None
    assert first_event(times(inf, 1.5, inf)) == ("barrier_breached", "barrier breached (|e_theta| reached k_theta)", 1.5)
    assert first_event(times(2.0, 1.5, 1.0))[0] == "nonfinite"
    assert first_event(times(0.5, inf, 0.5))[0] == "filter_escaped"  # same step: the metrics call it an escape


BLOW_UP = ["--set", "theta0=1.5707963", *FAST]
"""cos(theta0) ~ 3e-8: RK4 at 2.5e-5 s blows up at once (|theta| ~ 2e33 by t = 5e-5 s); numerically unresolved."""


def test_an_unresolved_run_states_no_verdict(capsys):
    """A blown-up integration is not the controller's doing: the summary says the verdicts are unknown
    (not "barrier breached" as how the run ended, nor "(46)-(48) hold: yes")."""
    code, out, err = run_cli(capsys, "simulate", *BLOW_UP)
    assert code == 0
    lines = out.splitlines()
    line = lambda key: next(x for x in lines if x.strip().startswith(key))  # noqa: E731
    assert line("status").split() == ["status", "numerically_unresolved"]
    assert line("verdicts").split(None, 1)[1].startswith("unknown: the run is numerically unresolved")
    ended = line("run ended").split(None, 2)[2]
    assert ended.startswith("at t = 5e-05 s, where |e_theta| reached k_theta in a numerically unresolved run "
                            "(not a verdict on the controller)"), ended
    for key in ("max |e_theta| / k_theta", "max |theta|", "filter (11) escaped", "rho (32)", "(16)", "k_req"):
        assert "unknown" in line(key) and "yes" not in line(key) and "NO" not in line(key), line(key)
    assert "hold: unknown" in line("k_req")
    assert line("numerically resolved").split()[2] == "NO"  # the certificate itself is still said


def test_record_every_sets_the_plot_sampling(capsys, tmp_path, figure_spy):
    saved, calls = figure_spy
    code, out, err = run_cli(capsys, "simulate", *FAST, "--record-every", "0.0025", "--json", "--plot", str(tmp_path))
    assert code == 0
    assert json.loads(out)["config"]["record_every"] == 0.0025
    t = calls[0]["res"].t
    assert t.shape == (21,)  # 0, 0.0025, ..., 0.05
    # samples at the first step point at or after each grid time; 0.0025 is 100 steps of 2.5e-5
    assert abs(t[1] - 0.0025) < 1e-12 and abs(t[-1] - 0.05) < 1e-12


def test_record_every_needs_plot(capsys):
    code, out, err = run_cli(capsys, "simulate", *FAST, "--record-every", "0.01")
    assert code == 2 and out == ""
    assert err.strip() == "blfdsc: error: record_every sets the sampling of the --plot figures: give --plot DIR with it"


BAD = [
    (["--set", "mass=0"], "mass must be > 0"),
    (["--set", "Ixx=-1e-3"], "Ixx must be > 0"),
    (["--set", "Izz=0"], "Izz must be > 0"),
    (["--set", "k_zeta=-2"], "k_zeta must be > 0"),
    (["--set", "K_eta=20,0,20"], "K_eta must be > 0"),
    (["--set", "A_eta=-5"], "A_eta must be > 0"),
    (["--set", "tau1=0"], "tau1 must be > 0"),
    (["--set", "tau2=-1e-3"], "tau2 must be > 0"),
    (["--set", "alpha_tau=eq19"], "alpha_tau must be > 0"),
    (["--set", "k_theta=0.3"], "k_theta must exceed the initial pitch error"),
    (["--set", "theta0=1.6"], "theta0 must satisfy"),
    (["--dt", "0"], "dt must be > 0"),
    (["--dt=-1e-4"], "dt must be > 0"),
    (["--dt", "2", "--horizon", "1"], "dt must be <= horizon"),
    (["--horizon", "abc"], "horizon must be a number"),
    (["--set", "bogus=1"], "unknown parameter 'bogus'"),
    (["--set", "k_zeta=fast"], "k_zeta must be a number"),
    (["--set", "k_zeta"], "--set takes NAME=VALUE"),
    (["--reference", "spiral"], "reference must be one of"),
    (["--preset", "nope"], "preset must be one of paper, level, got 'nope'"),  # the names, not a Python list
    (["--set", "k_zeta=1,2,3"], "--set k_zeta: takes one number"),
    (["--set", "K_eta=15,20"], "--set K_eta: takes one number or three comma-separated numbers"),
    (["--set", "K_eta=[1,2]"], "--set K_eta: takes one number or three comma-separated numbers (the phi, theta, psi "
                               "axes, e.g. --set K_eta=15,20,25), got '[1,2]'"),
    (["--set", "K_eta=[1,2,3]"], "--set K_eta: takes one number or three comma-separated numbers (the phi, theta, "
                                 "psi axes, e.g. --set K_eta=15,20,25), got '[1,2,3]'"),
    (["--record-every", "0"], "record_every must be > 0"),
    (["--record-every", "-0.1"], "record_every must be > 0"),
    (["--record-every", "20"], "record_every must be > 0 and <= horizon"),
    (["--record-every", "often"], "record_every must be a number"),
    # a negative number is an option's value, in every notation, so the option's own rule is said
    (["--scheme", "stiff", "--rtol", "-1e-5"], "rtol must be > 0, got '-1e-5'"),
    (["--scheme", "stiff", "--atol", "-1E-7"], "atol must be > 0, got '-1E-7'"),
    (["--dt", "-2.5e-5"], "dt must be > 0, got '-2.5e-5'"),
    (["--horizon", "-1e1"], "horizon must be > 0, got '-1e1'"),
    (["--record-every", "-1e-3"], "record_every must be > 0, got '-1e-3'"),
    (["--dt", "-inf"], "dt must be a finite number, got '-inf'"),
    ([*RK4, "--horizon", "60000"], "dt: 2400000000 RK4 steps of 2.5e-05 s over the 60000 s horizon"),
    ([*RK4, "--horizon", "1e9", "--dt", "1e-12"], "dt: 1000000000000000000000 RK4 steps"),
    (["--horizon", "1e9", "--dt", "1e-12"], "dt: 1000000000000000000000 steps of the stiff scheme"),
    ([*RK4, "--record-every", "1e-7", "--horizon", "0.5"],
     "record_every must be >= the step (2.5e-05 s): RK4 records at its step points, got 1e-07"),
    (["--scheme", "stiff", "--record-every", "1e-4", "--horizon", "0.5"], "record_every must be >= sample_dt (0.001 s)"),
    ([*RK4, "--record-every", "2.5e-5", "--horizon", "100"],
     "record_every: 4000001 samples (one every 2.5e-05 s over 100 s) x 1 run need a 0.688 GiB trajectory buffer"),
    (["--scheme", "rk4", "--rtol", "1e-3"], "rtol applies only to the stiff scheme, and this run's scheme is rk4"),
    ([*RK4, "--atol", "1e-6"], "atol applies only to the stiff scheme"),
    ([*RK4, "--sample-dt", "1e-3"], "sample_dt applies only to the stiff scheme"),
    ([*RK4, "--dt-max", "1e-4"], "dt_max applies only with dt = auto, and this run's dt is fixed (2.5e-05 s)"),
    (["--dt", "1e-3", "--dt-max", "1e-2"], "dt_max applies only with dt = auto"),  # the default scheme's fixed step
    (["--scheme", "stiff", "--dt", "1e-3", "--dt-max", "1e-2"], "dt_max applies only with dt = auto"),
    (["--scheme", "stiff", "--dtype", "float32", "--rtol", "1e-12"], "rtol must be >= 10 eps of float32 (1.19e-06)"),
]


@pytest.mark.parametrize("argv,msg", BAD, ids=[" ".join(a) for a, _ in BAD])
def test_bad_input_one_line_exit_2(capsys, tmp_path, argv, msg):
    plot_dir = tmp_path / "plots"
    code, out, err = run_cli(capsys, "simulate", *argv, "--plot", str(plot_dir))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("blfdsc: error: "), err
    assert msg in lines[0]
    assert "Traceback" not in err and out == ""
    assert not plot_dir.exists()  # nothing half-written


def test_console_script_exit_code_and_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "blfdsc_jax.cli", "simulate", "--set", "mass=-1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "blfdsc: error: mass must be > 0, got -1.0"


def test_a_reader_that_leaves_early_gets_no_traceback():
    """`blfdsc simulate --json | head -c 1`: the pipe closes before the output is written; the
    command ends quietly (exit 141, 128 + SIGPIPE, like other Unix tools), no traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "blfdsc_jax.cli", "simulate", "--json", *FAST],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # the reader is gone before simulate prints
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 141
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err


# ----------------------------------------------------------------------------- issue 23, second round

def test_simulate_defaults_to_the_stiff_scheme_and_rk4_is_one_flag_away(capsys):
    """The first run a user types is the stiff scheme's adaptive steps (README, "Command line"); the
    fixed-step RK4 at 2.5e-5 s is --scheme rk4 (the JSON contract test above runs it)."""
    code, out, err = run_cli(capsys, "simulate", "--json", "--horizon", "0.05")  # the suite's 1-lane stiff program
    assert code == 0
    cfg = json.loads(out)["config"]
    assert (cfg["scheme"], cfg["dt"], cfg["rtol"], cfg["atol"]) == ("rodas5p", "auto", 1e-7, 1e-9)
    code, out, err = run_cli(capsys, "simulate", "--json", *FAST)
    cfg = json.loads(out)["config"]
    assert code == 0 and (cfg["scheme"], cfg["dt"], cfg["n_steps"]) == ("rk4", 2.5e-5, 2000)


def test_a_run_that_compiles_nothing_does_not_say_it_compiles(capsys):
    """The compile notice is said only while XLA compiles: the second run of the same program in one
    process compiles nothing (before: "compiling on the first run ..." on every run)."""
    assert run_cli(capsys, "simulate", *FAST)[0] == 0
    code, out, err = run_cli(capsys, "simulate", *FAST)
    assert code == 0 and err.startswith("simulating 0.05 s at dt 2.5e-05 s"), err
    assert "compil" not in err, err


def test_the_compile_notice_is_said_while_a_program_compiles(monkeypatch):
    """A program the compilation cache does not hold (a fresh constant in it) is said once; the
    timer is replaced by one that fires at once, so nothing depends on how long XLA takes."""
    import random
    import threading

    import jax
    import jax.numpy as jnp

    from blfdsc_jax import cache

    class AtOnce:
        def __init__(self, after_s, fn):
            self.fn, self.daemon = fn, True

        def start(self):
            self.fn()

        def cancel(self):
            pass

    monkeypatch.setattr(threading, "Timer", AtOnce)
    said = []
    fresh = jax.jit(lambda x: x * random.random() + 1.0)  # a new constant: never in the cache
    with cache.compile_notice(lambda: said.append(1)):
        fresh(jnp.ones(3)).block_until_ready()
        fresh(jnp.ones(3)).block_until_ready()  # in memory now: no compile
    assert said == [1]
    with cache.compile_notice(lambda: said.append(2)):
        fresh(jnp.ones(3)).block_until_ready()
    assert said == [1]


def test_an_unresolved_run_s_json_has_no_raw_verdicts(capsys):
    """--json of a numerically unresolved run: every controller verdict is null (not a raw true or
    false), listed in unknown_verdicts; the certificate's own answers stay booleans."""
    code, out, err = run_cli(capsys, "simulate", *BLOW_UP, "--json")
    assert code == 0
    obj = json.loads(out)
    assert obj["status"] == "numerically_unresolved"
    verdicts = ["blf_held", "pitch_held", "filter_escaped", "barrier_breached", "k_theta_ok", "cond16", "cond17",
                "conditions_hold", "conditions_hold_hat"]
    assert obj["unknown_verdicts"] == verdicts
    assert all(obj[k] is None for k in verdicts)
    assert obj["numerically_resolved"] is False and isinstance(obj["finite"], bool)
    code, out, err = run_cli(capsys, "simulate", *FAST, "--json")  # a resolved run keeps its verdicts
    obj = json.loads(out)
    assert obj["blf_held"] is True and obj["pitch_held"] is True
    assert set(obj["unknown_verdicts"]) <= {"k_theta_ok", "cond16", "cond17", "conditions_hold", "conditions_hold_hat"}
    assert (obj["conditions_hold"] is None) == (not obj["constants_converged"])


def test_plot_figures_are_written_under_a_clearly_temporary_name(capsys, tmp_path, monkeypatch):
    """Each figure is drawn in memory, written as NAME.tmp<pid> in its folder, then renamed (before:
    NAME.png.tmp.png, left behind by a failed write); a failed write leaves nothing."""
    moves, real = [], os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (moves.append((str(a), str(b))), real(a, b))[1])
    figs = tmp_path / "figs"
    assert run_cli(capsys, "simulate", *FAST, "--plot", str(figs))[0] == 0
    names = ["fig2a_position.png", "fig2b_attitude.png", "fig3a_filter.png", "fig3b_filter_error.png"]
    ours = sorted(m for m in moves if m[1].startswith(str(figs)))  # (the compilation cache renames its own)
    assert ours == sorted((f"{figs / n}.tmp{os.getpid()}", str(figs / n)) for n in names)
    assert sorted(os.listdir(figs)) == names
    other = tmp_path / "other"

    def full_disk(a, b):
        if not str(b).startswith(str(other)):
            return real(a, b)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    code, out, err = run_cli(capsys, "simulate", *FAST, "--plot", str(other))
    assert code == 2 and out == ""
    assert err.strip().splitlines()[-1] == (f"blfdsc: error: --plot: cannot write the figures into {str(other)!r}: "
                                            "No space left on device"), err
    assert os.listdir(other) == []  # no temporary file left


def test_a_plot_folder_that_cannot_be_written_is_one_line_before_the_run(capsys, monkeypatch):
    """As root, /proc passes os.access yet takes no file: --plot is tried by writing, before any step."""
    from blfdsc_jax.sim import rollout as R

    monkeypatch.setattr(R, "rollout", lambda *a, **k: pytest.fail("ran before refusing the --plot folder"))
    for where, what in (("/proc", "write in"), ("/proc/blfdsc_figs", "create")):
        code, out, err = run_cli(capsys, "simulate", *FAST, "--plot", where)
        head = f"blfdsc: error: --plot: cannot {what} directory {where!r}: "
        assert code == 2 and out == "" and err.strip().startswith(head), err
        assert err.strip()[len(head):] in ("No such file or directory", "Permission denied"), err  # root, or not
