"""Rollout calls launched on the device and collected later, and the counters of where their time goes: compiling,
the device's stepping, and the world-steps stepped against those the rollouts asked for (`gp3 generate` writes
them to generate_stats.json). JAX dispatches a call asynchronously, so the host builds the next call's inputs while
the device steps this one (`mjx_backend.IN_FLIGHT` calls at most)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from gp3jax.execution.grasp_world import ApproachPlan


@dataclass
class Call:
    """A launched rollout call (`CallTimer._launch`): the padded jobs' plans, the device arrays it will return,
    when it was launched, and whether it compiled."""

    plans: list[ApproachPlan]
    result: Any
    launched: float
    fresh: bool


class CallTimer:
    """The counters of the rollout calls an object launches (`mjx_backend.MjxRollouts` is one): its own
    attributes, read between calls."""

    def __init__(self) -> None:
        self.compile_seconds = 0.0  # time spent in calls that compiled a new (structure, width)
        self.device_seconds = 0.0  # in compiled rollout calls that compiled nothing, results' transfer included
        self.world_steps = self.trajectory_steps = 0  # worlds x loop steps of the calls; of those, the rollouts'
        self._device_free = 0.0  # when the last collected call ended (`_collect`)

    def _launch(self, fn: Any, args: Sequence[Any], plans: list[ApproachPlan], width: int, loop: int,
                live: int) -> Call:
        """Launch stepper `fn` (`mjx_jax.make_jax_stepper`, `mjx_warp.make_warp_stepper`) on `args` for a call of
        `width` worlds, the first `live` of them real (the rest padding), looping `loop` steps; not waited for.
        A call that compiled counts as compiling: jit compiles inside the dispatch, whatever the device did."""
        programs = fn.cache_size()
        t0 = time.perf_counter()
        res = fn(*args)
        fresh = fn.cache_size() > programs
        if fresh:
            self.compile_seconds += time.perf_counter() - t0
        self.world_steps += fn.world_steps(np.array([p.num_steps for p in plans]), width, loop)
        self.trajectory_steps += sum(min(p.num_steps, loop) for p in plans[:live])
        return Call(plans=plans, result=res, launched=time.perf_counter(), fresh=fresh)

    def _collect(self, call: Call) -> tuple[np.ndarray, ...]:
        """The host arrays of a launched call, once the device has them. Device time is counted from the later of
        its launch and the previous call's end (the device steps calls one after another) to its end."""
        out = tuple(map(np.asarray, call.result))
        done = time.perf_counter()
        if not call.fresh:
            self.device_seconds += done - max(call.launched, self._device_free)
        self._device_free = done
        return out
