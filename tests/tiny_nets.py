"""A network config small enough for unit tests on 2 CPU cores (shared by the network and training tests)."""

from gp3jax.nets import NetConfig, SAConfig

TINY = NetConfig(
    name="tiny",
    sa1=SAConfig(npoint=16, radius=0.2, nsample=8, mlp=(8, 8, 16)),
    sa2=SAConfig(npoint=4, radius=0.4, nsample=8, mlp=(16, 16, 32)),
    global_mlp=(32, 64),
    prehensile_fc=(32, 16, 1),
    priority_fc=(32, 16, 8, 1),
)
