"""The names of GP3's search under their former module, for code and stored commands that import them from here.

The search lives in `gp3jax.search`: `base` (Evaluator, SearchInput, NodeEval, Plan), `tree` (Tree, transposition
chains, extract_plan), `batching` (node evaluations across a batch) and `search` (select/expand/backward); its
parameters (`SearchConfig`) in `gp3jax.config`.
"""

from gp3jax.config import DECISION_MODES as MODES  # noqa: F401
from gp3jax.config import SearchConfig  # noqa: F401
from gp3jax.decision import decide_all  # noqa: F401
from gp3jax.search.base import Evaluator, NodeEval, Plan, SearchInput, empty_evals, tree_where  # noqa: F401
from gp3jax.search.batching import (_decide, _node_eval, evaluate, evaluate_group, evaluate_many,  # noqa: F401
                                    group_size, map_roots, next_call, packing_width, packing_widths, root_group)
from gp3jax.search.search import (_make_nodes, _rollout_advance, _rollout_step, _rollouts, _store,  # noqa: F401
                                  backward, init_trees, score_roots, search, search_batch, search_trees, select,
                                  simulate)
from gp3jax.search.tree import (Tree, chain_tail, child_g, empty_trees, extract_plan, find_mask,  # noqa: F401
                                lookup_mask, node_kind)

# Former private names.
_empty_evals, _tree_where, _empty_trees = empty_evals, tree_where, empty_trees
_lookup, _find, _tail, _kind, _child_g = lookup_mask, find_mask, chain_tail, node_kind, child_g
