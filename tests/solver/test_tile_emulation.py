"""The shared-memory tile path of P2G and the collider splat runs only on a GPU; its CPU
emulation (AVATARBAKE_TILE_EMULATION=1, kernels.py) runs the same tile index arithmetic, block
layout and early exits, with a block's first thread clearing the tile and its last one flushing
it. In a process of its own: the switch is read when the kernels are built."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.fixture(scope="module")
def emulated():
    env = dict(os.environ, AVATARBAKE_TILE_EMULATION="1")
    script = Path(__file__).with_name("tile_emulation_check.py")
    run = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_emulated_tiles_add_the_plain_sums(emulated):
    """One P2G of two instances of a sheet wider than a tile reaches, on a tight and a roomy
    grid: the tiles' flushed sums equal the plain atomics to float rounding (a wrong tile index
    or instance would move mass to other nodes: an O(1) relative error)."""
    assert emulated["emulation"] is True
    for margin in (0, 4):
        assert emulated[f"p2g_margin{margin}_mass"] > 0
        assert emulated[f"p2g_margin{margin}_rel"] < 1e-5


def test_emulated_tiles_keep_the_motion(emulated):
    """Both tiles on (two instances, an attached vertex, the sample blocks' early exits): the cloth
    falls onto the sphere as with the plain kernels."""
    assert emulated["drop_success"]
    assert emulated["drop_motion"] > 0.01
    assert emulated["drop_max_diff"] < 1e-4
