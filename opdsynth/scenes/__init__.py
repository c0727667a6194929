"""Stage 2b, scenes: a room of several articulated objects in, one shard of the dataset out.

`geometry.py` measures each object once from its meshes (all-closed box, each part's box along its opening) and
holds the per-category size priors; `plan.py` draws, purely from seeds, a room (floor and 2-3 walls), the
objects' scales, poses and joint states (openings clamped so that they clear walls and neighbours), the
distractors (`placement.py`) and the cameras; `states.py` says which drawn states are worth rendering;
`room_look.py` draws the room's textures and light; `sapien_scene.py` builds that room in SAPIEN and renders
it; `shots.py` renders a scene's states and keeps the images that show what they open; `annotate.py` annotates
one image (visible-only masks, motion in the camera frame with the room as the world); `pipeline.py` renders
one scene end to end and writes its images, obj_info entries and shard; `task.py` makes one scene a batch task
(SceneTask: its content hash, renderer spec and files), which the one batch runner runs like an object;
`flavours.py` writes the records for OPD's loader or OPDMulti's; `check.py` re-renders a written dataset and
compares its masks. Imports assets, dataset and render.
"""
