"""Stage 4, learn: a rendered dataset in, a trained OpdRcnn and the paper's metrics out.

`model/`: OpdRcnn-C/-O on torchvision's Mask R-CNN (motion and extrinsic heads, losses, frames).
`evaluation/`: the paper's metrics (PDet, +M, +MA, +MAO; MDet), ground truth and baselines; needs no model.
`configs.py`: the torch-free configs of the runs (the CLI builds its options from them).
`data.py`: a split as torch `(image, target)` samples (the format read through `opdsynth.dataset.reader`).
`train.py`, `predict.py`: training runs and inference (`run_io.py`: a run's logs, atomic saves and valid
subset); `evaluate.py`: score a predictions file, a checkpoint or a baseline. Imports dataset only (never the
renderer).
"""
