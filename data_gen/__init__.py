"""Training-data generation for ψ (prehensile labels from approach rollouts) and φ (random-policy transitions).

Stages, one module each: `rollout` (approach rollouts on CPU
MuJoCo and their labels), `mjx_backend` (the same rollouts batched with MJX: `mjx_structure` its worlds' shared
models, `mjx_jax` and `mjx_warp` its two steppers, `mjx_calls` its calls' timing), `samples` (ψ samples and φ
transitions of a scene), `shards` (atomic shard files and the manifest), `generate` (resumable generation),
`reader` (shuffled fixed-size training batches) and `cli` (the `gp3 generate` sub-command).
Data flows one way: data_gen builds on gp3jax's stages up to the point clouds (scenes, world, sensing, grasp world,
oracle), and only gp3jax's later stages — training, network evaluation and the command line — read what it
writes (`gp3jax.training.runs`, `gp3jax.training.eval_nets`, `gp3jax.cli`).
"""

GENERATOR_VERSION = "gp3-datagen-1"
"""Written into every shard and the manifest; the reader refuses shards of any other version."""
