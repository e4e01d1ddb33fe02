"""Scoring the states of a search node: ψ (`psi`, `psi_pieces`), φ (`phi`), the pass sizes they share (`passes`)
and the `Evaluator`s built from them (`evaluators`)."""
