"""The labeled result dataset of a sweep: assembled from chunk files, written as NetCDF, loaded back.

One dimension per study axis (coordinates = the values), one variable per metric with its
``long_name`` and ``units`` (:data:`METRIC_INFO`), ``status`` as CF flags, ``invalid_reason``,
and attributes recording the study and the software that computed it.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np

from ..model import params as P
from .spec import Study, StudyError


METRIC_INFO = {
    "final_position_error": ("final |e_zeta|", "m"), "rms_position_error": ("RMS |e_zeta| over the last quarter", "m"),
    "max_abs_pitch": ("max |theta|", "rad"), "max_abs_e_theta": ("max |e_theta|", "rad"),
    "e_theta0": ("|e_theta(0)|", "rad"), "barrier_ratio": ("max |e_theta| / k_theta", "1"),
    "min_T_zd": ("inf T_zd", "N"), "max_norm_T_d": ("sup |T_d|", "N"), "c": ("c = sup |T_d| (28)", "N"),
    "S_x": ("S_x = sup |T_xd| (29)", "N"), "S_y": ("S_y = sup |T_yd| (30)", "N"), "L_z": ("L_z = inf T_zd (31)", "N"),
    "rho": ("rho (32)", "rad"), "k_theta_star": ("k_theta* = pi/2 - rho (34)", "rad"),
    "delta_bar": ("analytic delta bound", "kg/s"), "delta_hat": ("measured delta", "kg/s"),
    "alpha_hat": ("measured alpha of Lemma 1", "1"), "beta": ("beta = alpha c", "N"),
    "k_req": ("k_zeta required by (46)-(48) with delta_bar", "1/s"),
    "k_req_hat": ("k_zeta required by (46)-(48) with delta_hat", "1/s"),
    "conditions_margin": ("k_zeta / k_req", "1"), "conditions_margin_hat": ("k_zeta / k_req_hat", "1"),
    "eps1": ("sup |eta_d''| (53)", "rad/s^2"), "eps2": ("sup |eta_d'| (53)", "rad/s"),
    "filter_error": ("sup |eta_tilde| (20)", "rad"), "eq19_residual": ("tau2 - alpha_tau tau1 - 1 (19)", "s"),
    "rk4_excess": ("max RK4 over-amplification of a linearised mode", "1"),
    "rk4_stiffness_ratio": ("max dt rho(df/dx) / 2.785", "1"),
    "n_steps": ("RK4 steps taken", "1"), "min_dt": ("smallest RK4 step taken", "s"),
    "t_end": ("time the run ended (the horizon)", "s"),
    "stalled": ("dt auto: needed a step below dt_max/1000 (numerically unresolved)", "1"),
    "ub_tau1_term": ("(tau1 eps1)^2, first ultimate-bound term of (53)", "rad^2/s^2"),
    "ub_tau2_term": ("(tau2 eps2)^2, second ultimate-bound term of (53)", "rad^2/s^2"),
}


def assemble(st: Study, out_dir: str, flat, reasons, cfg, devices=None, order=None, write: bool = True):
    """Concatenate the chunk files into the labeled Dataset and write results.nc atomically."""
    import jax
    import xarray as xr

    from ..provenance import __version__
    from ..model.closed_loop import STATE_NAMES
    from ..sim.config import CERTIFICATE_TOL, STATUS

    n, C = st.n_cells, st.chunk
    parts = []
    for c in range(math.ceil(n / C)):
        with np.load(os.path.join(out_dir, "chunks", f"chunk_{c:05d}.npz")) as z:
            parts.append({k: z[k] for k in z.files})
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if order is not None:  # chunk rows are cells in packing order: back to grid order
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        data = {k: v[inv] for k, v in data.items()}
    shape = st.shape
    dims = [a.name for a in st.axes]
    valid = reasons == ""
    coords = {a.name: (a.name, a.values) for a in st.axes}
    ds = xr.Dataset(coords=coords)
    for k, v in data.items():
        if k == "invalid_reason":  # the engine's reasons (the same rules) are written below
            continue
        vec = v.ndim == 2
        arr = v.reshape(shape + ((3,) if vec else ()))
        vmask = valid.reshape(shape + ((1,) if vec else ()))
        if np.issubdtype(arr.dtype, np.floating):
            arr = np.where(vmask, arr, np.nan)
        d = dims + (["angle" if k[6:] in ("eta", "eta_dot", "eta_c", "eta_c_dot") else "xyz"] if vec else [])
        attrs = {}
        if k in METRIC_INFO:
            attrs = {"long_name": METRIC_INFO[k][0], "units": METRIC_INFO[k][1]}
        if k == "status":
            arr = np.where(valid.reshape(shape), arr, STATUS.index("invalid_config")).astype(np.int32)
            attrs = {"flag_values": np.arange(len(STATUS), dtype=np.int32), "flag_meanings": " ".join(STATUS)}
        if arr.dtype == np.int64:
            arr = arr.astype(np.int32)
        ds[k] = (d, arr, attrs)
    ds["invalid_reason"] = (dims, reasons.reshape(shape).astype(str))
    kth = flat["k_theta"].reshape(shape)
    ds["k_theta_margin"] = (dims, np.where(valid.reshape(shape), ds["k_theta_star"].values - kth, np.nan),
                            {"long_name": "k_theta* - k_theta ((34) holds where >= 0)", "units": "rad"})
    if "xyz" in ds.dims:
        ds = ds.assign_coords(xyz=["x", "y", "z"])
    if "angle" in ds.dims:
        ds = ds.assign_coords(angle=["phi", "theta", "psi"])
    devices = tuple(devices or jax.local_devices()[:1])
    dev = devices[0]
    ds.attrs = {
        "title": st.title or st.name, "study_name": st.name, "description": st.description,
        "study": json.dumps(st.config_json(), sort_keys=True), "package": "blfdsc_jax", "package_version": __version__,
        "jax_version": jax.__version__, "numpy_version": np.__version__, "preset": st.preset,
        "reference": st.reference, "horizon": float(cfg.horizon), "dt_requested": str(st.dt) if cfg.auto else float(st.dt),
        "dt": "auto" if cfg.auto else float(cfg.step), "dt_max": float(cfg.dt_max) if cfg.auto else float(cfg.step),
        "n_steps": int(np.max(data["n_steps"])) if cfg.auto else int(cfg.n_steps), "dtype": cfg.dtype,
        "check_every": int(cfg.block),
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')} x{len(devices)}",
        "certificate_tol": CERTIFICATE_TOL, "status_codes": " ".join(STATUS),
        "state_names": " ".join(STATE_NAMES),
        "fixed_parameters": json.dumps({k: np.asarray(v).tolist() for k, v in
                                        P.resolve(st.sets, preset=st.preset).items() if k not in dims}),
    }
    if write:
        tmp = os.path.join(out_dir, f"results.nc.tmp{os.getpid()}")
        ds.to_netcdf(tmp, engine="scipy", format="NETCDF3_64BIT")
        os.replace(tmp, os.path.join(out_dir, "results.nc"))
    return ds


def load_results(path: str):
    """Load a sweep's dataset (a results.nc path or its output directory) fully into memory."""
    import xarray as xr

    if os.path.isdir(path):
        path = os.path.join(path, "results.nc")
    if not os.path.exists(path):
        raise StudyError(f"no results at {path!r} (run blfdsc sweep first)")
    with xr.open_dataset(path, engine="scipy") as ds:
        return ds.load()
