"""The in-process backend (`backend=local`, the default): every chunk in this process, in order."""

from __future__ import annotations


class LocalBackend:
    """`map(task, shared, chunks)` is `[task(shared, chunk) for chunk in chunks]`.

    `chunk_size`: states or episodes a chunk; None keeps the trainer's own batching (one chunk
    a phase, `trainer.chunk` states a chunk in the improvement step), today's computation exactly."""

    name = "local"

    def __init__(self, chunk_size: int | None = None):
        self.chunk_size = chunk_size

    def map(self, task, shared, chunks: list, progress=None, desc: str = "") -> list:
        chunks = chunks if progress is None else progress(chunks, desc=desc)
        return [task(shared, chunk) for chunk in chunks]

    def close(self) -> None:
        """Nothing to release."""
