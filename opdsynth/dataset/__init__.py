"""The dataset format in code (docs/dataset_format.md describes exactly this package).

`records.py`: what one annotation holds (PartAnnotation, MotionRecord, in camera, object and ANOCS frames), the
format's vocabularies (category ids, motion types, flavours) and its camera (`intrinsic_K`).
`writer.py`: paths of the layout, per-object shards written atomically, the merge into OPD's COCO files.
`reader.py`: the one reader of the format (paths, COCO splits, model id, K, extrinsic, masks, scene fields),
used by inspect, validate, the scene check, the evaluator and learn's torch datasets; it loads no torch.
`scene_block.py`: the `opdsynth.scene` block of a scene image as typed records (the reader's `scene_of`).
`validate.py` checks a rendered dataset; `h5export.py` writes OPD's h5 layout. Takes split and label names
from assets; knows nothing of the renderer or the model.
"""
