"""Whole-frame deflate chunks read and written beside h5py, with the (de)compression on a thread pool.

h5py holds the GIL (and its own global lock) while HDF5's gzip filter inflates or deflates a chunk, so
threads that read frames take turns instead of working side by side. ISA-L's deflate (the ``isal``
package; CPython's ``zlib`` without it) produces and reads the same zlib format, two to three times faster
than zlib, and releases the GIL; for a dataset whose layout we can decode ourselves, the raw chunks are
moved with ``read_direct_chunk`` / ``write_direct_chunk`` (short, under h5py's lock) and the (de)compression
runs on a small module-wide pool.

The layout that qualifies (:func:`frame_chunk_shape`): an (F, H, W) uint8 dataset, chunked one frame per
chunk (1, H, W), whose filter pipeline is exactly one filter, deflate (so no shuffle, Fletcher-32 or
scale-offset). Anything else, and any chunk that is not a plain deflated frame (never written, stored with
a skipped filter, not inflating to H × W bytes), goes through h5py as before, so fill values and errors
on damaged data are h5py's.

h5py is imported only when a dataset is checked (``import vocalgrid.datasets`` stays free of it).
"""

from __future__ import annotations

import math
import os
import threading
import zlib
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from typing import Any

import numpy as np

try:  # ISA-L's deflate: the zlib format, two to three times faster, and it releases the GIL too
    from isal import isal_zlib as _codec

    _MAX_LEVEL = 3  # ISA-L's levels are 0–3 (0 still compresses)
except ImportError:  # pragma: no cover - isal is a dependency; the standard library's zlib serves without it
    _codec = zlib  # type: ignore[assignment]
    _MAX_LEVEL = 9

__all__ = ["chunk_pool", "frame_chunk_shape", "read_frame_chunks", "write_frame_chunks", "deflate_all"]

_pool: ThreadPoolExecutor | None = None
_pool_workers = 0
_pool_lock = threading.Lock()


def chunk_pool() -> tuple[ThreadPoolExecutor | None, int]:
    """The module-wide pool of one thread per usable core for (de)compression and its thread count; ``(None,
    1)`` on one core (the work is then done inline)."""
    global _pool, _pool_workers
    if _pool is None:
        with _pool_lock:
            from vocalgrid.toolkit.tracking.pipeline import default_workers

            workers = default_workers()
            if _pool is None and workers > 1:
                _pool_workers = workers
                _pool = ThreadPoolExecutor(workers, thread_name_prefix="vocalgrid-zlib")
    return (_pool, _pool_workers) if _pool is not None else (None, 1)


def _forget_pool() -> None:  # a forked child has none of the parent's threads: it starts its own pool
    global _pool, _pool_workers, _pool_lock
    _pool, _pool_workers, _pool_lock = None, 0, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def frame_chunk_shape(ds: Any) -> tuple[int, int] | None:
    """(H, W) when the h5py dataset ``ds`` is (F, H, W) uint8 in (1, H, W) chunks with deflate as its only
    filter (the layout this module reads and writes itself); ``None`` for anything else."""
    try:
        import h5py

        if ds.ndim != 3 or ds.dtype != np.uint8 or ds.dtype.names is not None:
            return None
        height, width = (int(n) for n in ds.shape[1:])
        if ds.chunks != (1, height, width):
            return None
        dcpl = ds.id.get_create_plist()
        if dcpl.get_layout() != h5py.h5d.CHUNKED or dcpl.get_nfilters() != 1:
            return None
        if dcpl.get_filter(0)[0] != h5py.h5z.FILTER_DEFLATE or ds.compression != "gzip":
            return None
        if ds.shuffle or ds.fletcher32 or ds.scaleoffset is not None:  # implied by one filter; cheap to say
            return None
        return height, width
    except Exception:  # an object we cannot inspect (damaged metadata, a closed file): h5py's path decides
        return None


def _batches(n: int, workers: int) -> int:
    """Frames per pool task: about four tasks per thread, so the threads finish together."""
    return max(1, math.ceil(n / (4 * workers)))


def read_frame_chunks(ds: Any, start: int, stop: int, shape: tuple[int, int]) -> np.ndarray:
    """Frames ``start:stop`` (0 ≤ start < stop ≤ F) of a dataset for which :func:`frame_chunk_shape` gave
    ``shape``, as a (stop − start, H, W) uint8 array equal to h5py's ``ds[start:stop]``.

    Raw chunks are read here in order and inflated on :func:`chunk_pool`; a frame whose chunk is not a
    plain deflated frame is read with h5py (its fill value, or h5py's error on damaged data).
    """
    height, width = shape
    nbytes = height * width
    n = stop - start
    out = np.empty((n, height, width), np.uint8)
    fallback: list[int] = []

    def inflate(items: list[tuple[int, bytes]]) -> list[int]:
        failed = []
        for k, raw in items:
            try:
                data = _codec.decompress(raw, bufsize=nbytes)
            except (zlib.error, _codec.error):
                failed.append(k)
                continue
            if len(data) != nbytes:
                failed.append(k)
                continue
            out[k] = np.frombuffer(data, np.uint8).reshape(height, width)
        return failed

    pool, workers = chunk_pool() if n > 1 else (None, 1)
    per_task = _batches(n, workers) if pool is not None else n
    futures: list[Future[list[int]]] = []
    batch: list[tuple[int, bytes]] = []
    try:
        for k in range(n):
            try:
                mask, raw = ds.id.read_direct_chunk((start + k, 0, 0))
            except Exception:  # never written (h5py raises RuntimeError), or unreadable: h5py reads it below
                fallback.append(k)
                continue
            if mask:  # a filter was skipped on this chunk: stored differently
                fallback.append(k)
                continue
            batch.append((k, raw))
            if len(batch) == per_task and k + 1 < n:
                futures.append(pool.submit(inflate, batch))  # type: ignore[union-attr]
                batch = []
        fallback.extend(inflate(batch))  # the last batch here, while the pool works on the others
    finally:
        wait(futures)  # no task may still write into ``out`` once this returns or raises
    for future in futures:
        fallback.extend(future.result())
    for k in sorted(fallback):
        out[k] = ds[start + k]
    return out


def write_frame_chunks(ds: Any, start: int, n: int, frame: Callable[[int], np.ndarray], level: int) -> None:
    """Write frames ``start … start + n − 1`` (within the dataset) of a dataset for which
    :func:`frame_chunk_shape` gave a shape: ``frame(k)`` (called on pool threads) is frame ``start + k`` as
    an (H, W) uint8 array; each is deflated at ``level`` on :func:`chunk_pool` and stored as its chunk
    (``write_direct_chunk``, in frame order). The file reads back as if h5py had written the frames."""
    height, width = (int(s) for s in ds.shape[1:])

    def deflate(ks: range) -> list[bytes]:
        chunks = []
        for k in ks:
            data = np.ascontiguousarray(frame(k), dtype=np.uint8)
            if data.shape != (height, width):
                raise ValueError(f"frame {start + k} must be ({height}, {width}), got {data.shape}")
            chunks.append(_codec.compress(data, min(level, _MAX_LEVEL)))
        return chunks

    pool, workers = chunk_pool() if n > 1 else (None, 1)
    if pool is None:
        parts = [deflate(range(n))]
    else:
        per_task = _batches(n, workers)
        futures = [pool.submit(deflate, range(a, min(a + per_task, n))) for a in range(per_task, n, per_task)]
        try:
            first = deflate(
                range(min(per_task, n))
            )  # the first batch here, while the pool works on the others
        finally:
            wait(futures)
        parts = [first, *(future.result() for future in futures)]  # every frame encoded before any is written
    k = int(start)
    for chunks in parts:
        for data in chunks:
            ds.id.write_direct_chunk((k, 0, 0), data, filter_mask=0)
            k += 1


def deflate_all(buffers: list[np.ndarray], level: int) -> list[bytes]:
    """Each array's bytes (C order) deflated at ``level`` in the zlib format (what HDF5's gzip filter stores),
    on :func:`chunk_pool`, in order."""
    level = min(level, _MAX_LEVEL)
    pool, _ = chunk_pool() if len(buffers) > 1 else (None, 1)
    if pool is None:
        return [_codec.compress(np.ascontiguousarray(b), level) for b in buffers]
    return list(pool.map(lambda b: _codec.compress(np.ascontiguousarray(b), level), buffers))
