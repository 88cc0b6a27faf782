"""`coalition.Client`: the training service from Python, over gRPC.

The message classes come from the service's own schema: `proto/` is compiled into the Rust
extension at build time (`_native.proto_descriptor_set()`), and the classes are made from
that descriptor set on import — nothing is generated or committed by hand, and the client
always speaks the protocol of the server it was built with. They are in `coalition.pb`
(`pb.ExperimentSpec`, `pb.Experiment`, …) for calls this class does not wrap.
"""

from __future__ import annotations

import hashlib
import os
import types
import uuid
from typing import Any, Iterable, Iterator

import grpc
import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from . import _native
from ._spec import SpecLike, spec_toml


def _load_schema() -> tuple[types.SimpleNamespace, descriptor_pool.DescriptorPool]:
    files = descriptor_pb2.FileDescriptorSet.FromString(_native.proto_descriptor_set()).file
    pool = descriptor_pool.DescriptorPool()
    for f in files:
        pool.Add(f)
    classes = {}
    for f in files:
        for name, desc in pool.FindFileByName(f.name).message_types_by_name.items():
            classes[name] = message_factory.GetMessageClass(desc)
    return types.SimpleNamespace(**classes), pool


pb, _pool = _load_schema()
_STATE = _pool.FindEnumTypeByName("coalition.v1.ExperimentState")
_VIEW = _pool.FindEnumTypeByName("coalition.v1.ExperimentView")
_ENDED = {"succeeded", "failed", "cancelled"}


def state_name(experiment: Any) -> str:
    """An experiment's state as the CLI prints it: `queued`, `running`, `succeeded`, …"""
    full = _STATE.values_by_number[experiment.state].name
    return full.removeprefix("EXPERIMENT_STATE_").lower()


class ServiceError(Exception):
    """A call the service refused: `code` is the gRPC code's name (`INVALID_ARGUMENT`,
    `NOT_FOUND`, …), `message` says which field and why."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code, self.message = code, message


class Client:
    """One tenant's connection to `coalition serve`.

    `server` is the gRPC address (`http://host:port`, `https://host:port` or `host:port`;
    default `$COALITION_SERVER`, else `http://127.0.0.1:50051`); `key` the tenant's API key
    (default `$COALITION_KEY`); `ca` a PEM file to check an `https://` server against.
    """

    def __init__(
        self, server: str | None = None, key: str | None = None, *, ca: str | None = None, timeout: float = 60.0
    ) -> None:
        server = server or os.environ.get("COALITION_SERVER") or "http://127.0.0.1:50051"
        key = key or os.environ.get("COALITION_KEY")
        if not key:
            raise ValueError("key: give the tenant's API key or set COALITION_KEY")
        if server.startswith("https://"):
            root = None
            if ca:
                with open(ca, "rb") as f:
                    root = f.read()
            self._channel = grpc.secure_channel(server[8:], grpc.ssl_channel_credentials(root))
        else:
            self._channel = grpc.insecure_channel(server.removeprefix("http://"))
        self._metadata = (("authorization", f"Bearer {key}"),)
        self._timeout = timeout

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _call(self, method: str, request: Any, response: type, *, stream: bool = False, timeout: float | None = None):
        path = f"/coalition.v1.Experiments/{method}"
        make = self._channel.unary_stream if stream else self._channel.unary_unary
        rpc = make(path, request_serializer=type(request).SerializeToString, response_deserializer=response.FromString)
        try:
            result = rpc(request, metadata=self._metadata, timeout=None if stream else (timeout or self._timeout))
            return _guard(result) if stream else result
        except grpc.RpcError as e:
            raise ServiceError(e.code().name, e.details()) from None

    def submit(
        self, spec: SpecLike, *, priority: int = 0, tags: Iterable[str] = (), request_id: str | None = None
    ) -> Any:
        """Queues an experiment from a spec (a TOML path, TOML text or a dict); returns the
        `pb.Experiment`. A repeat of `request_id` returns the first experiment."""
        req = pb.CreateExperimentRequest(
            request_id=request_id or f"py-{uuid.uuid4().hex[:16]}",
            spec_toml=spec_toml(spec),
            priority=priority,
            tags=list(tags),
        )
        return self._call("CreateExperiment", req, pb.Experiment)

    def get(self, experiment_id: str) -> Any:
        """The experiment (`pb.Experiment`: state, env steps, latest evaluation, spec, …)."""
        return self._call("GetExperiment", pb.GetExperimentRequest(id=experiment_id), pb.Experiment)

    def list(self, state: str | None = None, *, spec: bool = True) -> list[Any]:
        """Every experiment of the tenant (newest first), optionally of one state (`running`, …);
        `spec=False` leaves each one's spec out (`spec` unset, `spec_toml` empty): a table's rows,
        a fraction of the bytes."""
        number = 0
        if state:
            value = _STATE.values_by_name.get(f"EXPERIMENT_STATE_{state.upper()}")
            if value is None:
                valid = sorted(v.name.removeprefix("EXPERIMENT_STATE_").lower() for v in _STATE.values if v.number)
                raise ValueError(f"state: one of {', '.join(valid)} (got {state!r})")
            number = value.number
        view = _VIEW.values_by_name["EXPERIMENT_VIEW_FULL" if spec else "EXPERIMENT_VIEW_SUMMARY"].number
        out, token = [], ""
        while True:
            page = self._call(
                "ListExperiments",
                pb.ListExperimentsRequest(page_size=100, page_token=token, state=number, view=view),
                pb.ListExperimentsResponse,
            )
            out.extend(page.experiments)
            token = page.next_page_token
            if not token:
                return out

    def cancel(self, experiment_id: str) -> Any:
        """Asks a queued or running experiment to stop; returns it."""
        return self._call("CancelExperiment", pb.CancelExperimentRequest(id=experiment_id), pb.Experiment)

    def watch(self, experiment_id: str, *, keys: Iterable[str] = (), from_step: int = 0) -> Iterator[Any]:
        """The experiment's events as they happen (`pb.WatchEvent`: `experiment` first and at
        every state or progress change, `metrics` batches, `checkpoint`s); the iterator ends
        after the experiment ends."""
        req = pb.WatchExperimentRequest(id=experiment_id, keys=list(keys), from_step=from_step)
        return self._call("WatchExperiment", req, pb.WatchEvent, stream=True)

    def wait(self, experiment_id: str) -> Any:
        """Watches until the experiment ends; returns it in its final state."""
        last = self.get(experiment_id)
        for event in self.watch(experiment_id):
            if event.WhichOneof("event") == "experiment":
                last = event.experiment
        return last if state_name(last) in _ENDED else self.get(experiment_id)

    def metrics(self, experiment_id: str, keys: Iterable[str] = ()) -> dict[str, dict[str, np.ndarray]]:
        """Metric history: `{key: {"step": uint64 array, "value": float64 array}}`."""
        req = pb.GetMetricsRequest(id=experiment_id, keys=list(keys))
        resp = self._call("GetMetrics", req, pb.GetMetricsResponse)
        return {
            s.key: {"step": np.asarray(s.steps, np.uint64), "value": np.asarray(s.values, np.float64)}
            for s in resp.series
        }

    def download_policy(
        self,
        experiment_id: str,
        out: str | os.PathLike[str],
        format: str = "safetensors",
        source: str = "policy",
    ) -> str:
        """Writes the trained policy (`safetensors`, or `onnx`) to `out`; returns its SHA-256,
        checked against the server's before the file is put in place. `source="checkpoint"`:
        for an ended run, the policy of its latest checkpoint (a cancelled or failed run
        exports none)."""
        req = pb.DownloadPolicyRequest(id=experiment_id, format=format, source=source)
        chunks = self._call("DownloadPolicy", req, pb.DownloadChunk, stream=True)
        first = next(chunks, None)
        if first is None or first.WhichOneof("chunk") != "info":
            raise ServiceError("INTERNAL", "the download did not start with its header")
        digest, part = hashlib.sha256(), f"{os.fspath(out)}.part"
        with open(part, "wb") as f:
            for c in chunks:
                f.write(c.data)
                digest.update(c.data)
        if digest.hexdigest() != first.info.sha256:
            os.remove(part)
            raise ServiceError("DATA_LOSS", f"sha256 {digest.hexdigest()} differs from the server's {first.info.sha256}")
        os.replace(part, out)
        return first.info.sha256


def _guard(stream: Iterator[Any]) -> Iterator[Any]:
    """A server stream whose gRPC errors surface as `ServiceError`."""
    try:
        yield from stream
    except grpc.RpcError as e:
        raise ServiceError(e.code().name, e.details()) from None
