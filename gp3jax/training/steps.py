"""Training of ψ (binary cross-entropy, paper IV-B) and φ (one-step Bellman target of eq. (3), paper IV-C).

The train steps are pure functions `step(state, batch) -> (state, metrics)`, jit-compiled once per batch shape:
the network config and the training hyper-parameters are static fields of `TrainState`.

Batches (dicts of arrays, B states each):

* prehensile: points [B, M, 4], valid [B, M], label [B] float (1 prehensile, 0 not).
* priority:   points [B, M, 4], valid [B, M] of Q_{t,i}^X; reward [B] (1 or -p); done [B] (0 / 1);
  next_points [B, S, M, 4], next_valid [B, S, M] of the Q_{t,j}^{X_{i}}; next_mask [B, S] bool, which of them
  exist (j not in {t, i}, present, not removed). The target is r + γ (1 - d) max_j φ_target(Q'_j), with the max
  over existing next states and 0 when there is none.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, Mapping

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from gp3jax.nets import NETS, prehensile, priority
from gp3jax.nets.pointnet2 import NetConfig, Params, apply_batched, check_inputs

Batch = Mapping[str, jax.Array]


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation hyper-parameters (hashable: a static part of TrainState).

    loss:          "huber" or "mse" for φ's TD error (ψ always uses binary cross-entropy on logits).
    target_update: "copy" (target_params <- params every `target_period` steps) or "polyak"
                   (target_params <- (1 - tau) target_params + tau params after every step).
    """

    learning_rate: float = 1e-3
    max_grad_norm: float = 1.0
    weight_decay: float = 0.0
    gamma: float = 0.9
    loss: str = "huber"
    huber_delta: float = 1.0
    target_update: str = "copy"
    target_period: int = 100
    tau: float = 0.005

    def __post_init__(self) -> None:
        if self.loss not in ("huber", "mse"):
            raise ValueError(f"loss must be 'huber' or 'mse', got {self.loss!r}")
        if self.target_update not in ("copy", "polyak"):
            raise ValueError(f"target_update must be 'copy' or 'polyak', got {self.target_update!r}")
        if self.target_period <= 0 or not 0.0 < self.tau <= 1.0:
            raise ValueError(f"need target_period > 0 and 0 < tau <= 1, got {self.target_period}, {self.tau}")


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class TrainState:
    """Params, optimiser state, step count and (φ only, else None) target-network params; net name, network
    config and train config are static metadata."""

    params: Params
    opt_state: Any
    step: jax.Array
    target_params: Params | None
    net: str = dataclasses.field(metadata=dict(static=True))
    cfg: NetConfig = dataclasses.field(metadata=dict(static=True))
    train_cfg: TrainConfig = dataclasses.field(metadata=dict(static=True))


def make_optimizer(train_cfg: TrainConfig) -> optax.GradientTransformation:
    """Global-norm clipping then AdamW (plain Adam at weight_decay 0)."""
    return optax.chain(
        optax.clip_by_global_norm(train_cfg.max_grad_norm),
        optax.adamw(train_cfg.learning_rate, weight_decay=train_cfg.weight_decay),
    )


def create_train_state(
    key: jax.Array, net: str, cfg: NetConfig, train_cfg: TrainConfig = TrainConfig(), params: Params | None = None
) -> TrainState:
    """A fresh TrainState for net "prehensile" or "priority", from `params` or a new init."""
    if net not in NETS:
        raise ValueError(f"unknown net {net!r}; known: {sorted(NETS)}")
    if params is None:
        params = NETS[net].init(key, cfg)
    target = jax.tree.map(jnp.copy, params) if net == "priority" else None
    return TrainState(
        params=params,
        opt_state=make_optimizer(train_cfg).init(params),
        step=jnp.zeros((), jnp.int32),
        target_params=target,
        net=net,
        cfg=cfg,
        train_cfg=train_cfg,
    )


def _vmap_net(fn, params: Params, points: jax.Array, valid: jax.Array, cfg: NetConfig) -> jax.Array:
    """fn(params, [M, 4], [M], cfg) -> scalar mapped over points [..., M, 4]."""
    return apply_batched(functools.partial(fn, cfg=cfg), params, points, valid)


def _apply_updates(state: TrainState, grads: Params) -> tuple[Params, Any]:
    tx = make_optimizer(state.train_cfg)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    return optax.apply_updates(state.params, updates), opt_state


@jax.jit
def prehensile_train_step(state: TrainState, batch: Batch) -> tuple[TrainState, dict[str, jax.Array]]:
    """One Adam step of ψ on binary cross-entropy of logits. Metrics: loss, accuracy (threshold 0.5)."""
    label = batch["label"].astype(jnp.float32)

    def loss_fn(params):
        logit = _vmap_net(prehensile.logit_one, params, batch["points"], batch["valid"], state.cfg)
        return optax.sigmoid_binary_cross_entropy(logit, label).mean(), logit

    (loss, logit), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    params, opt_state = _apply_updates(state, grads)
    acc = jnp.mean((logit > 0) == (label > 0.5))
    new = dataclasses.replace(state, params=params, opt_state=opt_state, step=state.step + 1)
    return new, {"loss": loss, "accuracy": acc}


def bellman_target(target_params: Params, batch: Batch, cfg: NetConfig, gamma: float) -> jax.Array:
    """r + γ (1 - d) max_j φ_target(Q'_j), [B]; the max is over next_mask, 0 where no next state exists."""
    nxt = _vmap_net(priority.value_one, target_params, batch["next_points"], batch["next_valid"], cfg)  # [B, S]
    mask = batch["next_mask"].astype(bool)
    best = jnp.where(jnp.any(mask, axis=-1), jnp.max(jnp.where(mask, nxt, -jnp.inf), axis=-1), 0.0)
    done = batch["done"].astype(jnp.float32)
    return batch["reward"].astype(jnp.float32) + gamma * (1.0 - done) * best


def td_error(params: Params, target_params: Params, batch: Batch, cfg: NetConfig, gamma: float) -> jax.Array:
    """φ(Q) - Bellman target, [B]."""
    q = _vmap_net(priority.value_one, params, batch["points"], batch["valid"], cfg)
    return q - bellman_target(target_params, batch, cfg, gamma)


@jax.jit
def priority_train_step(state: TrainState, batch: Batch) -> tuple[TrainState, dict[str, jax.Array]]:
    """One Adam step of φ towards the (stopped-gradient) target of eq. (3), then the target-network update.

    Metrics: loss, td_abs (mean |TD error| before the step), value (mean φ(Q)).
    """
    tc = state.train_cfg
    target = jax.lax.stop_gradient(bellman_target(state.target_params, batch, state.cfg, tc.gamma))

    def loss_fn(params):
        q = _vmap_net(priority.value_one, params, batch["points"], batch["valid"], state.cfg)
        err = q - target
        if tc.loss == "huber":
            loss = optax.huber_loss(err, delta=tc.huber_delta).mean()
        else:
            loss = jnp.mean(err**2)
        return loss, (q, err)

    (loss, (q, err)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    params, opt_state = _apply_updates(state, grads)
    step = state.step + 1
    if tc.target_update == "polyak":
        target_params = optax.incremental_update(params, state.target_params, tc.tau)
    else:
        copy = step % tc.target_period == 0
        target_params = jax.tree.map(lambda p, t: jnp.where(copy, p, t), params, state.target_params)
    new = dataclasses.replace(state, params=params, opt_state=opt_state, step=step, target_params=target_params)
    return new, {"loss": loss, "td_abs": jnp.mean(jnp.abs(err)), "value": jnp.mean(q)}


_REQUIRED = {
    "prehensile": ("points", "valid", "label"),
    "priority": ("points", "valid", "reward", "done", "next_points", "next_valid", "next_mask"),
}


def check_batch(net: str, batch: Mapping[str, Any], cfg: NetConfig) -> None:
    """Raise ValueError when a (full data set or mini-) batch lacks keys or has inconsistent shapes."""
    missing = [k for k in _REQUIRED[net] if k not in batch]
    if missing:
        raise ValueError(f"{net} batch lacks {missing}; needs {list(_REQUIRED[net])}")
    check_inputs(batch["points"], batch["valid"], cfg)
    n = np.shape(batch["points"])[0]
    bad = [k for k in _REQUIRED[net] if np.shape(batch[k])[:1] != (n,)]
    if bad:
        raise ValueError(f"{net} batch entries {bad} do not share the leading size {n} of points")
    if net == "priority":
        check_inputs(batch["next_points"], batch["next_valid"], cfg)
        if np.shape(batch["next_mask"]) != np.shape(batch["next_points"])[:2]:
            raise ValueError(f"next_mask {np.shape(batch['next_mask'])} must be [B, S] of next_points "
                             f"{np.shape(batch['next_points'])}")


def fit(
    state: TrainState,
    data: Mapping[str, np.ndarray],
    num_steps: int,
    batch_size: int,
    seed: int = 0,
    log_every: int = 10,
    progress: bool = True,
) -> tuple[TrainState, list[dict[str, float]]]:
    """Train for `num_steps` on minibatches drawn uniformly (without replacement within a batch) from `data`.

    data: arrays with a shared leading size N, keys as the module's batch of `state.net`. Returns the final
    state and the metrics of every `log_every`-th step (plus "step"), also shown on a tqdm bar.
    """
    check_batch(state.net, data, state.cfg)
    step_fn = prehensile_train_step if state.net == "prehensile" else priority_train_step
    n = int(np.shape(data["points"])[0])
    if batch_size > n:
        raise ValueError(f"batch_size {batch_size} exceeds the {n} samples in data")
    rng = np.random.default_rng(seed)
    history: list[dict[str, float]] = []
    bar = tqdm(range(num_steps), desc=f"train {state.net}", disable=not progress)
    for k in bar:
        idx = rng.choice(n, size=batch_size, replace=False)
        state, metrics = step_fn(state, {key: jnp.asarray(np.asarray(v)[idx]) for key, v in data.items()})
        if (k + 1) % log_every == 0 or k == num_steps - 1:
            row = {name: float(v) for name, v in metrics.items()}
            row["step"] = int(state.step)
            history.append(row)
            bar.set_postfix({name: f"{v:.4g}" for name, v in row.items() if name != "step"})
    return state, history
