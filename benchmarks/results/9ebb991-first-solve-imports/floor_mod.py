import numba
import numpy as np


@numba.njit(cache=True)
def f(x):
    return x + 1.0
