"""Stage 2, render: one object in, one shard of the dataset out.

`plan.py` draws, purely from seeds, every state and camera of an object (RenderConfig, the paper's Bates
views); `sapien_renderer.py` loads and articulates it in SAPIEN and renders RGB, depth and part segmentation;
`annotate.py` turns masks and joint poses into dataset records; `backgrounds.py` composites; `pipeline.py` runs
one ObjectTask (the batch task of an object) end to end and writes its shard (a TaskResult says how it went), under
the content hash of `hashing.py`; `warmup.py` pays a
process's start-up ahead of its first object. Randomised looks: `randomize.py` (seeded draws of light,
materials, environment maps), `depth_noise.py` (sensor depth), `envmaps.py` (maps and the BRDF table).
Imports assets and dataset.
"""
