"""Angle helpers shared by the error systems and the rejoin catch-up (light: numpy only)."""
from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi
