"""Stage 3, batch: many objects in, a whole dataset out.

One runner for objects and scenes: `tasks.py` is the task protocol that an object (render/pipeline.ObjectTask)
and a scene (scenes/task.SceneTask) implement, with resume's checks and the process's renderer cache; `jobs.py`
makes a run's tasks (each kind reads its own config); `runner.py` resolves the objects (a manifest, a data root,
or the embedded demo), skips the complete tasks, runs an executor, merges the shards and writes report.json
(one RunReport back); `executors.py` runs tasks in this process, in renderer processes (each a channel of its
own, so a dying worker costs only its task) or on a Ray cluster. Imports assets, dataset, render and scenes.
"""
