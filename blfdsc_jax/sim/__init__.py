"""Integrating the closed loop: step schemes, per-lane measurements, the certificate, devices, rollouts.

=================  ================================================================
module             what it holds
=================  ================================================================
``config``         :class:`SimConfig` (static settings), time rules, ``STATUS``
``rk4``            classical RK4 step, its stability function and stability region
``metrics``        streaming per-run measurements (``observe``, ``update``, ``finalize``)
``certificate``    linearised stability of the step on the closed loop's spectrum
``carry``          what a lane carries between blocks; the observed vector field
``fixed``          the fixed-step RK4 scheme
``auto``           ``dt = "auto"``: stiffness-controlled RK4
``schemes``        the compiled program for a config (scheme selection, vmap, shard_map, jit)
``devices``        which devices the lanes run on
``rollout``        the public rollout API
=================  ================================================================

Imports point one way: ``sim`` uses :mod:`blfdsc_jax.model` and :mod:`blfdsc_jax.analysis` only.
"""
