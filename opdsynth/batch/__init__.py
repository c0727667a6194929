"""Stage 3, batch: many objects in, a whole dataset out.

One runner for objects and scenes: `tasks.py` is the task protocol that an object (render/pipeline.ObjectTask)
and a scene (scenes/task.SceneTask) implement, with resume's checks and the process's renderer cache; `config.py`
holds the run's records (RunConfig and its job: ObjectsJob or ScenesJob, each a kind that knows its tasks and what
it reads) and `jobs.py` makes a run's tasks; `runner.py` resolves the objects (a manifest, a data root,
or the embedded demo), skips the complete tasks, runs an executor, merges the shards and writes report.json
(one RunReport back), holding the output folder for itself (`lock.py`: a kernel lock, a second live run is
refused); `staging.py` commits what a task wrote in its staging folder (files into place, then its shard), so a
task killed at any moment leaves nothing that no shard lists; `executors.py` runs tasks in this process, in
renderer processes (each a channel of its own, so a dying worker costs only its task) or on a Ray cluster.
Imports assets, dataset, render and scenes.
"""
