"""Training and validation batches: per-step randomness, photometric jitter, prefetching.

Every training batch is a function of (seed, step) only (:func:`step_rng`), so a resumed run
draws exactly the batches an uninterrupted one would have drawn, however far ahead the
:class:`Prefetcher` thread ran.
"""

from __future__ import annotations

import queue
import threading

import numpy as np
import torch
from steptrack.errors import StepError


def photometric(batch: dict, rng: np.random.Generator) -> None:
    """Random gain/bias per sample (same for its 3 crops), in place: lighting robustness."""
    b = batch["test_crop"].shape[0]
    gain = np.exp(rng.normal(0, 0.2, b)).astype(np.float32)
    bias = rng.normal(0, 8.0, b).astype(np.float32)
    for key, shape in (("mem_crops", (b, 1, 1, 1, 1)), ("test_crop", (b, 1, 1, 1))):
        x = batch[key].astype(np.float32) * gain.reshape(shape) + bias.reshape(shape)
        batch[key] = np.clip(x, 0, 255).astype(np.uint8)


def to_torch(batch: dict, device: torch.device) -> dict[str, torch.Tensor]:
    """The batch's arrays as tensors on ``device``."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in batch.items()}


def step_rng(seed: int, step: int) -> np.random.Generator:
    """The randomness of one training step: a function of (seed, step) only, so a resumed
    run draws exactly the batches an uninterrupted one would have drawn."""
    return np.random.default_rng([seed, step])


def make_batch(sampler, seed: int, step: int, batch_size: int, photo: bool) -> dict:
    """The training batch of ``step`` (1-based)."""
    rng = step_rng(seed, step)
    batch = sampler.sample_batch(rng, batch_size)
    if photo:
        photometric(batch, rng)
    return batch


class Prefetcher:
    """Makes the batches of steps ``first, first + 1, ...`` in a background thread (OpenCV
    releases the GIL); each batch depends only on (seed, step), never on how far ahead the
    thread ran. A failure in the thread (a labelled image missing on disk) fails the run
    at the next :meth:`get` with one line, instead of a thread traceback and a hang."""

    def __init__(
        self, sampler, seed: int, first: int, batch_size: int, photo: bool, depth: int = 3
    ) -> None:
        self.q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._error_step = first

        def work():
            step = first
            try:
                while not self._stop.is_set():
                    batch = make_batch(sampler, seed, step, batch_size, photo)
                    step += 1
                    while not self._stop.is_set():
                        try:
                            self.q.put(batch, timeout=0.2)
                            break
                        except queue.Full:
                            continue
            except BaseException as e:  # noqa: BLE001 - reported by get() in the main thread
                self._error = e
                self._error_step = step

        self.t = threading.Thread(target=work, daemon=True)
        self.t.start()

    def get(self) -> dict:
        """The next batch; raises StepError (one line) once the thread failed or stopped."""
        while True:
            try:
                return self.q.get(timeout=0.2)
            except queue.Empty:
                if self._error is not None:
                    raise self._failure() from None
                if not self.t.is_alive():
                    raise StepError("training batches stopped: the batch thread ended") from None

    def _failure(self) -> StepError:
        e = self._error
        text = (str(e).strip().splitlines() or [type(e).__name__])[0]
        if isinstance(e, StepError):
            return StepError(f"training batch of step {self._error_step}: {text}")
        return StepError(
            f"training batch of step {self._error_step} failed ({type(e).__name__}: {text})"
        )

    def close(self) -> None:
        self._stop.set()
        self.t.join(timeout=5)


def validation_batches(sampler, n: int, batch_size: int, seed: int = 12345) -> list[dict]:
    """A fixed set of validation samples (same seed every time, so scores are comparable)."""
    rng = np.random.default_rng(seed)
    out, left = [], n
    while left > 0:
        k = min(batch_size, left)
        out.append(sampler.sample_batch(rng, k))
        left -= k
    return out
