"""Stage 3, batch: many objects in, a whole dataset out.

`runner.py` resolves the objects (a manifest, a data root, or the embedded demo), skips those already
complete, runs an executor, merges the shards and writes report.json; `executors.py` runs the ObjectTasks in
this process, in renderer processes (each a channel of its own, so a dying worker costs only its object) or on
a Ray cluster. Imports assets, dataset and render.
"""
