"""opdsynth: synthetic data of openable parts, after OPDSynth (Jiang et al., ECCV 2022).

One package a pipeline stage; each imports only the stages below it (tests/test_architecture.py checks it):

    assets   PartNet-Mobility folders (or opdsynth's own objects) -> Manifest of ObjectRecords (relabelled parts,
             closed states, splits, coverage)
    dataset  the on-disk format in code: records (PartAnnotation, MotionRecord), writer and merge, reader,
             validate, h5 export; imports assets' label and split names only
    render   one ObjectTask -> one shard: plan (cameras, states), SAPIEN, annotate, backgrounds, warm-up
    batch    many tasks -> a dataset: resolve and skip, worker processes or Ray, merge, report.json
    learn    a dataset -> OpdRcnn (model/), training, prediction, the paper's metrics (evaluation/)
    inspect  looking at data (preview, stats, the relabelling review page)

`doctor.py` (what is installed and working) sits beside them. `import opdsynth` works without SAPIEN or torch;
the renderer and the model are imported when asked for.
"""

__version__ = "0.2.0"
