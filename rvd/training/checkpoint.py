"""Checkpoints: model, optimiser, RNG states and iteration, written atomically."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rvd.atomic import atomic_path
from rvd.errors import DataError


def save_checkpoint(path: str | Path, *, iteration: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint at ``path`` (temporary name in the same folder, then ``os.replace``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "iteration": int(iteration),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "rng": {"torch": torch.get_rng_state(),
                "numpy": np.random.get_state(),  # noqa: NPY002 - the global state, saved as is
                "python": random.getstate(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None},
        "extra": extra or {},
    }
    with atomic_path(p) as tmp:
        torch.save(state, tmp)
    return p


def load_checkpoint(path: str | Path, *, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None,
                    restore_rng: bool = True) -> dict[str, Any]:
    """Load a checkpoint into ``model`` (and ``optimizer``); returns its dict (``iteration``, ``extra``)."""
    p = Path(path)
    try:
        state = torch.load(p, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise DataError(f"{p}: missing") from None
    except Exception as exc:  # a truncated or foreign file
        raise DataError(f"{p}: not a readable checkpoint: {exc}") from None
    try:
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError) as exc:
        raise DataError(f"{p}: model: does not fit this model: {str(exc).splitlines()[0]}") from None
    if optimizer is not None:
        optimizer.load_state_dict(state["optimizer"])
    if restore_rng:
        rng = state["rng"]
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])  # noqa: NPY002 - restoring the global state
        random.setstate(rng["python"])
        if rng.get("cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(rng["cuda"])
    return state
