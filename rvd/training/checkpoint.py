"""Checkpoints: model, optimiser, RNG states and iteration, written atomically and byte-reproducibly.

``torch.save`` to a path stores that path's name inside the archive (every record is filed under
``<stem>/``), and an atomic write's temporary name holds the writer's PID: a resumed run's files then
differ byte-wise from an uninterrupted run's, tensors equal. So everything here is serialised to
bytes first (:func:`state_bytes`: the records under torch's fixed ``archive/``) and those bytes are
written atomically (:func:`rvd.atomic.write_bytes_atomic`): the same state gives the same file.

The same state, not merely equal values: pickle writes a string or container it has seen before as
a back-reference to it, by object identity, and a resumed run's optimiser holds the strings it read
from the checkpoint where an uninterrupted one holds the interpreter's own (``"lr"``, ``"betas"``).
:func:`canonical` rebuilds the containers and interns every string, so equal values pickle alike.
"""

from __future__ import annotations

import io
import random
import sys
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rvd.atomic import write_bytes_atomic
from rvd.errors import DataError


def canonical(obj: Any) -> Any:
    """``obj`` with its dicts, lists and tuples rebuilt and every string interned (module docstring).

    Tensors, arrays and numbers are kept as they are; an ``OrderedDict`` stays one, with its
    ``_metadata`` (a state dict's module versions).
    """
    if isinstance(obj, str):
        return sys.intern(str(obj))
    if isinstance(obj, OrderedDict):
        out = OrderedDict((canonical(k), canonical(v)) for k, v in obj.items())
        meta = getattr(obj, "_metadata", None)
        if meta is not None:
            out._metadata = canonical(meta)  # type: ignore[attr-defined]
        return out
    if isinstance(obj, dict):
        return {canonical(k): canonical(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [canonical(v) for v in obj]
    if isinstance(obj, tuple) and type(obj) is tuple:
        return tuple(canonical(v) for v in obj)
    return obj


def state_bytes(obj: Any) -> bytes:
    """``torch.save(canonical(obj))`` as bytes: no file name enters the archive and equal values pickle
    alike, so equal states give equal bytes."""
    buf = io.BytesIO()
    torch.save(canonical(obj), buf)
    return buf.getvalue()


def checkpoint_state(*, iteration: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                     extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """What a checkpoint holds: iteration, model and optimiser state, the torch / numpy / python / CUDA RNG
    states, and ``extra`` (the config, a gradient scaler's state)."""
    return {
        "iteration": int(iteration),
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "rng": {"torch": torch.get_rng_state(),
                "numpy": np.random.get_state(),  # noqa: NPY002 - the global state, saved as is
                "python": random.getstate(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None},
        "extra": extra or {},
    }


def save_checkpoint(path: str | Path, *, iteration: int, model: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    extra: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint at ``path``: its bytes (:func:`state_bytes`) through a temporary name, then ``os.replace``."""
    p = Path(path)
    data = state_bytes(checkpoint_state(iteration=iteration, model=model, optimizer=optimizer, extra=extra))
    return write_bytes_atomic(p, data)


def load_checkpoint(path: str | Path, *, model: torch.nn.Module, optimizer: torch.optim.Optimizer | None = None,
                    restore_rng: bool = True, data: bytes | None = None) -> dict[str, Any]:
    """Load a checkpoint into ``model`` (and ``optimizer``); returns its dict (``iteration``, ``extra``).

    ``data``: the checkpoint's bytes, read elsewhere (rank 0 broadcasts them to the other ranks of a
    data-parallel run); ``path`` then only names it in messages.
    """
    p = Path(path)
    try:
        state = torch.load(io.BytesIO(data) if data is not None else p, map_location="cpu", weights_only=False)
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
            cuda_states = rng["cuda"][:torch.cuda.device_count()]
            torch.cuda.set_rng_state_all(cuda_states)
    return state
