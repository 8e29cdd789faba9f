"""Data: label files, synthetic field images, training data sets."""
