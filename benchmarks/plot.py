"""throughput.png: lane-steps/s against batch size, the project with its ceiling and peers."""

from __future__ import annotations

from .plan import DT


def plot(R, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, ax = plt.subplots(figsize=(7.5, 5))
    ok = [r for r in R["rollout"] if "error" not in r]
    for d, c in (("float64", "C0"), ("float32", "C1")):
        rs = sorted([r for r in ok if r["dtype"] == d], key=lambda r: r["B"])
        if rs:
            ax.plot([r["B"] for r in rs], [r["lane_steps_per_s"] for r in rs], "o-", color=c, label=f"project rollout {d}")
    for c in R["ceiling"]:
        if "error" not in c and len(c["cores"]) > 1:
            ax.axhline(c["rhs_lane_evals_per_s"] / 4, color="C0" if c["dtype"] == "float64" else "C1", ls=":",
                       label=f"RHS ceiling / 4 ({c['dtype']}, batch {c['B']})")
    bd = R.get("breakdown") or {}
    br = bd.get("bare_rk4", [])
    if br:
        ax.plot([r["B"] for r in br], [r["lane_steps_per_s"] for r in br], "s--", color="C2", label="bare RK4 in JAX (float64)")
    npr = (R["peers"].get("numpy") or {}).get("runs", [])
    if npr:
        ax.plot([r["B"] for r in npr], [r["lane_steps_per_s"] for r in npr], "^--", color="C3", label="NumPy RK4 (float64)")
    dx = (R["peers"].get("diffrax") or {}).get("rk4")
    if dx:
        ax.plot([dx["B"]], [dx["lane_steps_per_s"]], "D", color="C4", label="diffrax RK4 (float64)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size (lanes)")
    ax.set_ylabel("lane-steps / s (RK4 steps × lanes ÷ wall s)")
    ax.set_title(f"blfdsc_jax rollout throughput, paper case, dt={DT:g} ({R['machine']['cores_used']} cores, {R['plan']['mode']})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return True
