"""What the suite measures: the model case's constants and the quick / full plans."""

from __future__ import annotations

DT = 2.5e-5  # the project's default step: stable on the paper case over 10 s
T_FULL = 10.0  # the paper case's horizon
N_FULL = 400_000  # RK4 steps of one full rollout at DT
KZ_RANGE = (4.0, 12.0)  # lanes: k_zeta = linspace(4, 12, B); k_zeta <= ~3 escapes (11) before 10 s


def make_plan(quick):
    if quick:
        return {
            "mode": "quick", "chunks": 2,
            "rollouts": [("float64", 8, 400), ("float32", 8, 400)],
            "steps_check": ("float64", 8, 200),  # same B as the accuracy lanes, other step count
            "cert_check": None, "api_check": None, "hlo_B": 8,
            "acc_lanes": 8, "n_acc": 400, "scipy_lanes": [0], "np_batches": [64], "np_lane_steps": 2e4,
            "np_check_steps": 400,
            "ceiling": [("float64", 256, 200), ("float32", 256, 200)], "ceiling_1core": None,
            "dfx_rk4_B": 64, "dfx_rk4_steps": 200, "tsit5_B": [8], "tsit5_max_steps": 100_000,
            "tol_ladder": {"LSODA": [1e-6, 1e-10], "Radau": [1e-6, 1e-8], "Tsit5": [1e-4, 1e-8],
                           "numbalsoda": [1e-6, 1e-10]},
            "nbl_check_horizon": 1.0, "nbl_reps": 1, "nbl_rhs_evals": 20_000,
            "bare_runs": [(8, 400)], "breakdown_B": 8, "breakdown_evals": 50, "one_check": False,
            "plateau": [8], "compare_B": 8,
            "modes": [("fixed", 1, 8, 0.01), ("fixed", 2, 8, 0.01), ("auto", 2, 8, 0.05)],
        }
    steps = {1: 20000, 8: N_FULL, 64: 10000, 512: 4000, 2048: 2000, 8192: 1000, 65536: 600}
    return {
        "mode": "full", "chunks": 5,
        "rollouts": [(d, B, s) for d in ("float64", "float32") for B, s in steps.items()],
        "steps_check": ("float64", 8, 20000),
        "cert_check": None, "api_check": ("float64", 512, 2000), "hlo_B": 2048,
        "acc_lanes": 8, "n_acc": N_FULL, "scipy_lanes": [0, 7], "np_batches": [64, 2048, 8192],
        "np_lane_steps": 3e5, "np_check_steps": 2000,
        "ceiling": [("float64", 8192, 1000), ("float32", 8192, 1000)], "ceiling_1core": ("float64", 8192, 500),
        "dfx_rk4_B": 8192, "dfx_rk4_steps": 400, "tsit5_B": [1, 16], "tsit5_max_steps": 1_000_000,
        "tol_ladder": {"LSODA": [1e-6, 1e-8, 1e-10, 1e-12, 1e-13], "Radau": [1e-6, 1e-8, 1e-10],
                       "Tsit5": [1e-4, 1e-6, 1e-8, 1e-10],
                       # a decade apart: a solve costs milliseconds, and the tiers fall between decades
                       "numbalsoda": [1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11, 1e-12, 1e-13]},
        # the numbalsoda peer's self-check runs the paper case over the full horizon
        "nbl_check_horizon": T_FULL, "nbl_reps": 3, "nbl_rhs_evals": 200_000,
        "bare_runs": [(1, 20000), (2048, 2000), (8192, 1000)], "breakdown_B": 2048, "breakdown_evals": 200,
        "plateau": [2048, 8192, 65536], "compare_B": 8192,
        # fixed-step rows run 1 s and are projected to 10 s (constant cost per step); dt = auto runs the
        # full 10 s (its steps follow the trajectory's stiffness)
        "modes": [("fixed", 1, 512, 1.0), ("fixed", 2, 512, 1.0), ("auto", 1, 512, T_FULL), ("auto", 2, 512, T_FULL)],
    }
