"""Theorem 1's conditions as pure functions of measured constants and gains: (46)-(48), (16)-(17),
(32)-(34).  Imports :mod:`blfdsc_jax.model` only."""
