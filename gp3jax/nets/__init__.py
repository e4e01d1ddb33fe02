"""Pure-JAX PointNet++ networks of GP3: ψ (`prehensile`) and φ (`priority`), their configs and weight files."""

from gp3jax.nets import prehensile, priority
from gp3jax.nets.pointnet2 import CONFIGS, PAPER, SMALL, NetConfig, SAConfig, get_config

NETS = {"prehensile": prehensile, "priority": priority}
"""Network modules by the name stored in weight files."""

__all__ = ["CONFIGS", "NETS", "PAPER", "SMALL", "NetConfig", "SAConfig", "get_config", "prehensile", "priority"]
