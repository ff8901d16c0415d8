"""Independent numpy versions of the networks the learners use, for tests that check them by hand."""

import numpy as np


def np_mlp(params, x):
    """ReLU MLP forward pass from a flax ``Dense_i`` params dict, in float64."""
    layers = sorted(params, key=lambda name: int(name.split("_")[1]))
    for i, name in enumerate(layers):
        x = x @ np.asarray(params[name]["kernel"], np.float64) + np.asarray(params[name]["bias"], np.float64)
        if i < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x
