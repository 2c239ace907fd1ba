"""The labeled result dataset of a sweep: assembled from chunk files, written as NetCDF, loaded back.

One dimension per study axis (coordinates = the values), one variable per metric with its
``long_name`` and ``units`` (the catalogue :mod:`.variables`, also as :data:`METRIC_INFO`),
``status`` and ``binding`` as CF flags, ``invalid_reason``, and attributes recording the study
and the identity of the software that computed it.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..model import params as P
from . import variables as V
from .outdir import atomic_write
from .spec import Study, StudyError
from .variables import METRIC_INFO  # noqa: F401  (re-exported: the catalogue's name → (long_name, units))


def assemble(st: Study, out_dir: str, parts, cfg, flat, devices=None, order=None, write: bool = True,
             identity=None, record=None, device: str | None = None):
    """The labeled Dataset of a study from its chunks' arrays (``parts``, in chunk order); with
    ``write`` it is also written to ``out_dir/results.nc`` atomically (recorded in ``record``, the
    directory's :class:`~.outdir.Manifest`, if given).

    Every variable and coordinate carries ``long_name`` (and ``units`` where it is a number, CF
    flags where it is a code: :mod:`.variables`); the attributes record the study, the simulation
    settings and ``identity`` (:func:`blfdsc_jax.provenance.identity`: what computed it);
    ``device``: the ``device`` attribute's text when the chunks were not computed on ``devices``
    (a cluster's workers).
    """
    import jax
    import xarray as xr

    from ..provenance import __version__
    from ..model.closed_loop import STATE_NAMES
    from ..sim.config import CERTIFICATE_TOL, STATUS

    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    if order is not None:  # chunk rows are cells in packing order: back to grid order
        inv = np.empty_like(order)
        inv[order] = np.arange(len(order))
        data = {k: v[inv] for k, v in data.items()}
    shape = st.shape
    dims = [a.name for a in st.axes] + (["sample"] if st.sample is not None else [])
    coords = {a.name: (a.name, a.values, {**V.attributes(a.name), "spec": a.spec}) for a in st.axes}
    if st.sample is not None:  # the sample index, each sampled parameter's values along it (study.montecarlo)
        from .montecarlo import sample_coords

        coords.update(sample_coords(st))
    ds = xr.Dataset(coords=coords)
    for k, v in data.items():
        vec = v.ndim == 2
        arr = v.reshape(shape + ((3,) if vec else ()))
        if arr.dtype == np.int64:
            arr = arr.astype(np.int32)
        ds[k] = (dims + ([V.vector_dim(k)] if vec else []), arr, V.attributes(k))
    valid = data["invalid_reason"].reshape(shape) == ""
    kth = flat["k_theta"].reshape(shape)
    ds["k_theta_margin"] = (dims, np.where(valid, ds["k_theta_star"].values - kth, np.nan),
                            V.attributes("k_theta_margin"))
    for dim, (_, labels) in V.COMPONENTS.items():
        if dim in ds.dims:
            ds = ds.assign_coords({dim: (dim, list(labels), V.attributes(dim))})
    devices = tuple(devices or jax.local_devices()[:1])
    dev = devices[0]
    ds.attrs = {
        "title": st.label, "study_name": st.name, "description": st.description,
        "study": json.dumps(st.config_json(), sort_keys=True), "package": "blfdsc_jax", "package_version": __version__,
        "jax_version": jax.__version__, "numpy_version": np.__version__, "preset": st.preset,
        "reference": st.reference, "horizon": float(cfg.horizon), "scheme": cfg.scheme,
        "dt_requested": "auto" if cfg.auto else float(cfg.dt), "dt": "auto" if cfg.auto else float(cfg.step),
        "n_steps": int(np.max(data["n_steps"])) if cfg.auto else int(cfg.n_steps), "dtype": cfg.dtype,
        "check_every": int(cfg.block),
        "device": device or f"{dev.platform}:{getattr(dev, 'device_kind', '')} x{len(devices)}",
        "certificate_tol": CERTIFICATE_TOL, "status_codes": " ".join(STATUS),
        "state_names": " ".join(STATE_NAMES),
        "fixed_parameters": json.dumps({k: np.asarray(v).tolist() for k, v in
                                        P.resolve(st.sets, preset=st.preset).items()
                                        if k not in dims and k not in (st.sample.params if st.sample else ())}),
        **(identity or {}),
    }
    if cfg.auto:
        ds.attrs["dt_max"] = float(cfg.dt_max)
    if cfg.stiff:
        ds.attrs.update(rtol=float(cfg.rtol), atol=float(cfg.atol), sample_dt=float(cfg.sample_dt))
    summary = None
    if st.sample is not None:  # the design and the probabilities in the attributes, and in summary.json
        from .montecarlo import attach_summary

        summary = attach_summary(ds, st)
    if write:
        atomic_write(os.path.join(out_dir, "results.nc"), bytes(ds.to_netcdf(engine="scipy", format="NETCDF3_64BIT")),
                     record=record, own_only=True)  # never over a results.nc you edited or wrote
        if summary is not None:
            atomic_write(os.path.join(out_dir, "summary.json"), summary, record=record)
    return ds


def load_results(path: str):
    """Load a sweep's dataset (a results.nc path or its output directory) fully into memory."""
    import xarray as xr

    if os.path.isdir(path):
        path = os.path.join(path, "results.nc")
    if not os.path.exists(path):
        raise StudyError(f"no results at {path!r} (run blfdsc sweep first)")
    try:
        with xr.open_dataset(path, engine="scipy") as ds:
            return ds.load()
    except (OSError, TypeError, ValueError) as e:  # not NetCDF-3 (xarray's chained errors end in a netCDF4 hint)
        raise StudyError(f"{path!r} is not a sweep's results.nc ({type(e).__name__}: xarray's scipy engine cannot "
                         "read it)") from None
