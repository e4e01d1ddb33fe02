"""GP3's tree search, in the layout of mctx: `base` (types), `tree` (the tree and what is read off it),
`batching` (node evaluations across a batch) and `search` (the select/expand/backward loop). Import the modules;
this package re-exports nothing, so that `gp3jax.planning.search.search` stays the module."""
