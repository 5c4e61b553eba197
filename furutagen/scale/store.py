"""A sweep's results as a Zarr store, written chunk by chunk, resumable.

The store records a hash of everything that determines the results (plant structure and
parameters per run, initial states, input, grid, method, tolerances, kept rows, chunking) and,
per chunk, whether it is complete. ``--resume`` reopens a store, refuses it if the hash differs
(a different sweep), and computes only the chunks not marked complete. A chunk is marked
complete only after its arrays are written, so an interrupted sweep never counts a half-written
chunk as done.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from furutagen.core.errors import InputError


def inputs_hash(**inputs) -> str:
    """sha256 of the inputs (arrays by their bytes and shape, the rest as sorted JSON)."""
    h = hashlib.sha256()
    for key in sorted(inputs):
        value = inputs[key]
        h.update(key.encode())
        if isinstance(value, np.ndarray):
            h.update(str(value.shape).encode() + str(value.dtype).encode())
            h.update(np.ascontiguousarray(value).tobytes())
        else:
            h.update(json.dumps(value, sort_keys=True, default=str).encode())
    return h.hexdigest()


class SweepStore:
    """``x`` (R, K, 4), ``energy`` (R, K), ``stats`` (R, 4), ``failed`` (R,), ``done`` (chunks,)."""

    def __init__(self, path, digest: str, runs: int, kept: int, chunks: list, resume: bool, meta: dict):
        try:
            import zarr
        except ImportError:
            raise InputError("a .zarr output needs the distributed extra: pip install 'furutagen[distributed]'") from None
        self.path, self.chunks = Path(path), chunks
        if resume:
            if not self.path.exists():
                raise InputError(f"--resume: there is no store at {str(path)!r} to resume")
            try:
                self.group = zarr.open_group(str(path), mode="r+")
                recorded = self.group.attrs["inputs_sha256"]
            except Exception as exc:   # not a furutagen store
                raise InputError(f"--resume: {str(path)!r} is not a furutagen sweep store ({exc})") from None
            if recorded != digest:
                raise InputError(f"--resume: {str(path)!r} holds a different sweep (its inputs differ: "
                                 "model, parameters, grid, input, method or chunking); refusing to mix them")
            return
        if self.path.exists():
            raise InputError(f"{str(path)!r} exists: give --resume to continue it, or another --out")
        self.group = zarr.open_group(str(path), mode="w")
        size = max(1, chunks[0][1] - chunks[0][0])
        self.group.create_array(name="x", shape=(runs, kept, 4), chunks=(size, kept, 4), dtype="f8",
                                fill_value=np.nan)
        self.group.create_array(name="energy", shape=(runs, kept), chunks=(size, kept), dtype="f8",
                                fill_value=np.nan)
        self.group.create_array(name="stats", shape=(runs, 4), chunks=(size, 4), dtype="i8", fill_value=0)
        self.group.create_array(name="failed", shape=(runs,), chunks=(size,), dtype="bool", fill_value=False)
        self.group.create_array(name="done", shape=(len(chunks),), chunks=(len(chunks),), dtype="bool",
                                fill_value=False)
        self.group.attrs.update({"inputs_sha256": digest, "generator": "furutagen sweep", **meta})

    def done_chunks(self) -> set:
        return {int(i) for i in np.nonzero(self.group["done"][:])[0]}

    def write(self, j: int, a: int, b: int, part: dict) -> None:
        self.group["x"][a:b] = part["x"]
        self.group["energy"][a:b] = part["energy"]
        self.group["stats"][a:b] = part["stats"]
        self.group["failed"][a:b] = np.array([f is not None for f in part["failure"]])
        if any(part["failure"]):
            reasons = dict(self.group.attrs.get("failures", {}))
            reasons.update({str(a + i): f for i, f in enumerate(part["failure"]) if f})
            self.group.attrs["failures"] = reasons
        done = self.group["done"]
        done[j] = True          # last: a chunk counts as done only once its data are in

    def write_index(self, arrays: dict) -> None:
        for name, values in arrays.items():
            values = np.asarray(values)
            if name in self.group:
                continue
            self.group.create_array(name=name, shape=values.shape, dtype=values.dtype)[...] = values
