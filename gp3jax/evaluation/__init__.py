"""Closed-loop runs of planners: one episode (`episode`: plan, relocate, re-observe, re-plan), one episode as a
worker process runs it (`worker`), Table I over scenarios, episodes and planners (`harness`, `gp3 evaluate`) and
its summary (`summary`). Import the modules; this package re-exports nothing."""
