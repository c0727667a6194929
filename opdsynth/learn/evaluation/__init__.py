"""The paper's metrics on predictions against a split's ground truth; baselines (MostFreq, RandMot)."""
