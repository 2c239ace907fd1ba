"""Studies: what to run (``spec``), running it in resumable chunks (``engine``), the labeled result
dataset (``dataset``), progress (``progress``) and the pictures (``heatmaps`` for sweeps, ``figures``
for the paper's Fig. 2-3 of one run; the only matplotlib users).  Imports :mod:`blfdsc_jax.sim`,
:mod:`blfdsc_jax.analysis` and :mod:`blfdsc_jax.model`."""
