"""Shared fixtures: an explicit rng, one torch thread, and pygame quiet on a headless box."""

import os

import numpy as np
import pytest
import torch

os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
torch.set_num_threads(1)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
