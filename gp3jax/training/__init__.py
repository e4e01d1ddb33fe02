"""Learning ψ and φ: the train steps and losses (`steps`), training runs from generated shards (`runs`, `gp3
train`) and ψ scored against simulator labels (`eval_nets`, `gp3 eval-nets`). Import the modules; this package
re-exports nothing."""
