"""From a cloud to a plan: the planner's settings (`config`), the prehensile decision of eq. (2) (`decision`),
wide objects as pieces (`pieces`), corridor pruning of ψ's pairs (`pruning`), the tree search (`search/`), node
scoring by ψ and φ (`scoring/`), the GP3 `planner`, planning from an observation file (`observed_plan`) or from depth
segments (`segmented_planner`), and the baselines of Table I (`baselines/`). Import the modules; this package
re-exports nothing."""
