"""The committed release checkpoint (``releases/separation``) still fits the trainer's state."""

from __future__ import annotations

import jax
import numpy as np
from conftest import ROOT

from jaxuam.runtime.runio import read_json
from jaxuam.training.config import TrainConfig
from jaxuam.training.driver import lane_keys, setup
from jaxuam.training.release import RELEASE_FILE, load_release

RELEASE = ROOT / "releases" / "separation"


def test_the_committed_release_fits_this_code_and_resumes_where_its_history_ends():
    # Read against this code's shapes without compiling: a change to the training state that
    # would strand the release on the next machine fails here.
    saved = read_json(RELEASE / "config.json")
    config = TrainConfig.from_json(saved["train"])
    s = setup(config, saved["rewards"])
    template = jax.eval_shape(s.init, lane_keys(s), s.lane_params)
    state, meta = load_release(RELEASE / RELEASE_FILE, template)
    done, history = meta["chunks_done"], meta["history"]
    assert 0 < done < s.n_chunks and len(history) == done * len(s.lanes)
    assert int(np.asarray(state["env_steps"])[0]) == done * config.chunk_steps
    assert int(np.asarray(state["chunks"])[0]) == done
    kept = jax.tree_util.tree_leaves(state["best"])
    assert kept and all(np.all(np.isfinite(np.asarray(x))) for x in kept)
