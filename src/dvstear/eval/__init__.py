"""Accuracy evaluation on the twin (against its ground truth) and of the paper's measurements."""
