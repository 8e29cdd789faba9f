"""`rowdetr serve --prelabel-backend ray[=ADDRESS]`: pre-label jobs whose forward passes run on Ray.

Only the predictions move: this server still chooses each batch, reads its files, and writes its rows through
the store with the cursor (`PrelabelRunner._write`), so a batch commits whole, human rows are never touched and
a restarted job goes on after its last committed image, whichever side crashed. Ray gets the files' bytes and
decodes them itself, so this process neither decodes nor runs the network for a job.

The model goes to Ray as the checkpoint's bytes (in Ray's object store, once per model version), so a cluster's
machines need no copy of this server's files. The actor is restarted by Ray if it dies, and its call retried.
"""

from __future__ import annotations

import logging
import tempfile
import threading
from collections.abc import Callable
from concurrent.futures import Future
from pathlib import Path
from typing import TYPE_CHECKING, Any

from annotations.store import Store
from rowdetr.inference import ModelImage, Prediction
from rowdetr.predictors import CLASSICAL, TORCH, load_predictor

from .jobs import PrelabelRunner
from .model_service import ModelService

if TYPE_CHECKING:
    from rowdetr.predictors import RowPredictor

log = logging.getLogger("rowdetr.jobs")

RAY_BACKEND = "ray"  # `--prelabel-backend ray[=ADDRESS]`; the default backend is the server's model thread
MODEL_BACKEND = "model"
RAY_NAMESPACE = "rowdetr"  # where the servers' pre-label actors are named


def parse_prelabel_backend(text: str) -> str | None:
    """`--prelabel-backend`: None for the model thread, "" for a local Ray, or the Ray cluster's address."""
    name, equals, address = text.partition("=")
    if name == MODEL_BACKEND and not equals:
        return None
    if name == RAY_BACKEND:
        if equals and not address:
            raise ValueError(f"{text!r}: give the Ray address after '=' (e.g. ray=auto), or plain 'ray'")
        return address
    raise ValueError(f"{text!r}: choose {MODEL_BACKEND!r}, {RAY_BACKEND!r} or '{RAY_BACKEND}=ADDRESS'")


class PrelabelActor:
    """On Ray: the predictors of the model versions asked for, each loaded from its checkpoint's bytes once."""

    def __init__(self, refine: bool, field_prior: bool, runtime: str, threads: int, with_classical: bool = False):
        import torch

        torch.set_num_threads(threads)
        self.options = (refine, field_prior, runtime, threads, with_classical)
        self.predictors: dict[str, RowPredictor] = {}
        self.folder = Path(tempfile.mkdtemp(prefix="rowdetr-prelabel-"))

    def predict(self, version: str, checkpoint: bytes | None, images: list[bytes], threshold: float,
                batch_size: int) -> list[Prediction]:
        predictor = self.predictors.get(version)
        if predictor is None:
            refine, field_prior, runtime, threads, with_classical = self.options
            path: str | Path = CLASSICAL
            if checkpoint is not None:
                path = self.folder / f"model-{len(self.predictors)}.pt"
                path.write_bytes(checkpoint)
            predictor = load_predictor(path, refine=refine, field_prior=field_prior, runtime=runtime, threads=threads,
                                       with_classical=with_classical)
            self.predictors[version] = predictor
        return predictor.predict_batch(images, threshold, False, batch_size)


class RayPrelabelRunner(PrelabelRunner):
    """A `PrelabelRunner` whose batches are predicted by one actor on Ray (`address` None: a local Ray)."""

    def __init__(self, store: Store, model: ModelService, address: str | None,
                 checkpoint_of: Callable[[str], Path], refine: bool, field_prior: bool, runtime: str = TORCH,
                 threads: int = 1, with_classical: bool = False, **runner_options: Any):
        super().__init__(store, model, **runner_options)
        self.address = address
        self.checkpoint_of = checkpoint_of  # a network's model_version -> its checkpoint file (the registry)
        self._actor_options = (refine, field_prior, runtime, threads, with_classical)
        self._actor: Any = None
        self._checkpoints: dict[str, Any] = {}  # network version -> ObjectRef of the checkpoint's bytes
        self._lock = threading.Lock()  # the job's thread and its fallback share the actor

    def _model_input(self, predictor: RowPredictor, path: Path) -> ModelImage | bytes:
        return path.read_bytes()  # decoded on Ray

    def _predict(self, inputs: list[ModelImage | bytes], threshold: float, batch_size: int, version: str
                 ) -> Future[list[Prediction]]:
        network = getattr(self.model.predictor_for(version), "network_version", None)  # None: the classical detector
        actor, checkpoint = self._ray_side(network)
        return actor.predict.remote(network or CLASSICAL, checkpoint, inputs, threshold, batch_size).future()

    def _ray_side(self, network: str | None) -> tuple[Any, Any]:
        """The actor (started on first use) and the checkpoint's bytes in Ray's object store."""
        import ray

        from rowdetr.ray_predict import LOCAL_CPUS, connect

        with self._lock:
            if self._actor is None:
                refine, field_prior, runtime, threads, with_classical = self._actor_options
                connect(self.address, num_cpus=max(LOCAL_CPUS, threads))  # a local Ray must fit the actor
                remote = ray.remote(num_cpus=threads, max_restarts=-1, max_task_retries=3)(PrelabelActor)
                # named after this server process, so a cluster's operator sees whose actor it is
                self._actor = remote.options(name=f"prelabel-{self.owner}", namespace=RAY_NAMESPACE).remote(
                    refine, field_prior, runtime, threads, with_classical)
                log.info("pre-label jobs predict on Ray (%s)", self.address or "local")
            if network is None:
                return self._actor, None
            if network not in self._checkpoints:
                self._checkpoints[network] = ray.put(self.checkpoint_of(network).read_bytes())
            return self._actor, self._checkpoints[network]

    def stop(self, timeout: float = 30.0) -> None:
        super().stop(timeout)
        if self._actor is not None:
            import ray

            ray.kill(self._actor)
            self._actor = None
