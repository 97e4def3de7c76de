"""The client: typed results over the generated ati.v1 stubs."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, Iterable, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import grpc

from ._proto import ati_pb2 as pb
from ._proto import ati_pb2_grpc as rpc


# ------------------------------------------------------------------ errors


class AtiError(Exception):
    """A call the daemon refused or could not serve: ``code`` is the gRPC status, ``message`` the daemon's words."""

    def __init__(self, code: grpc.StatusCode, message: str, method: str):
        super().__init__(f"{method}: {code.name}: {message}")
        self.code = code
        self.message = message
        self.method = method


class InvalidArgument(AtiError):
    """A bad request: the message names the field (``readings.lux``, ``modality``, ...)."""


class NotFound(AtiError):
    pass


class Unauthenticated(AtiError):
    """A mutation without the daemon's bearer token, or with a wrong one."""


class PermissionDenied(AtiError):
    pass


class Unavailable(AtiError):
    """The daemon is not reachable (not running, wrong address) or is shutting down."""


_BY_CODE = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
}


def _raise(e: grpc.RpcError, method: str) -> "AtiError":
    code = e.code() if hasattr(e, "code") else grpc.StatusCode.UNKNOWN
    details = (e.details() if hasattr(e, "details") else None) or str(e)
    return _BY_CODE.get(code, AtiError)(code, details, method)


# ------------------------------------------------------------------ results


@dataclass(frozen=True)
class Inference:
    label: str
    class_id: int
    confidence: float
    uncertainty: float
    latency_ms: float

    @staticmethod
    def _from(m: Any) -> "Inference":
        return Inference(m.label, m.class_id, m.confidence, m.uncertainty, m.latency_ms)


@dataclass(frozen=True)
class Route:
    """The router's decision on a frame: ``local``, ``escalate`` or ``resample``, and its four conditions."""

    route: str
    uncertain: bool
    quality_ok: bool
    deadline_ok: bool
    benefit_ok: bool

    @staticmethod
    def _from(m: Any) -> "Route":
        name = pb.Route.Name(m.route).removeprefix("ROUTE_").lower()
        return Route(name, m.uncertain, m.quality_ok, m.deadline_ok, m.benefit_ok)


def _knobs(s: Any) -> Dict[str, float]:
    return {k.name: k.value for k in s.knobs}


@dataclass(frozen=True)
class Decision:
    """One L1/L2 decision: ``setting`` is what L1 lets reach the sensor (knob -> physical value)."""

    modality: str
    at_ns: int
    context: int
    arm: int
    propensity: float
    from_table: bool
    baseline: Dict[str, float]
    setting: Dict[str, float]
    units: Dict[str, str]
    clamped: bool
    clamp_reasons: List[str]
    violations: List[str]
    qv: Dict[str, float]
    l3: Optional[Inference]
    route: Optional[Route]
    detections: List[Inference]
    raw: Any = field(repr=False, compare=False)

    @staticmethod
    def _from(m: Any) -> "Decision":
        return Decision(
            modality=m.modality,
            at_ns=m.at_ns,
            context=m.context,
            arm=m.arm,
            propensity=m.propensity,
            from_table=m.from_table,
            baseline=_knobs(m.baseline),
            setting=_knobs(m.setting),
            units={k.name: k.unit for k in m.setting.knobs},
            clamped=m.clamped,
            clamp_reasons=list(m.clamp_reasons),
            violations=list(m.violations),
            qv=dict(m.qv.metrics),
            l3=Inference._from(m.l3) if m.HasField("l3") else None,
            route=Route._from(m.route) if m.HasField("route") else None,
            detections=[Inference._from(d) for d in m.detections],
            raw=m,
        )


@dataclass(frozen=True)
class Modality:
    name: str
    device: str
    mode: str
    contexts: int
    arms: int
    consolidated: int
    signals: List[str]
    knobs: List[str]
    strategy: str
    backend: str
    rate_hz: float
    payload: str
    l3: bool
    l3_model: str
    frames: int
    raw: Any = field(repr=False, compare=False)

    @staticmethod
    def _from(m: Any) -> "Modality":
        return Modality(
            m.name, m.device, _mode_name(m.mode), m.contexts, m.arms, m.consolidated, list(m.signals), list(m.knobs), m.strategy,
            m.backend, m.rate_hz, m.payload, m.l3, m.l3_model, m.frames, m,
        )


@dataclass(frozen=True)
class TableCell:
    context: int
    bins: List[int]
    consolidated: bool
    arm: int
    offsets: List[int]
    value: float
    visits: int
    consolidated_at_ns: int
    #: arm -> (pulls, mean, sd)
    stats: Dict[int, Tuple[int, float, float]]


@dataclass(frozen=True)
class Table:
    modality: str
    contexts: int
    arms: int
    mode: str
    cells: List[TableCell]
    raw: Any = field(repr=False, compare=False)

    @property
    def consolidated(self) -> int:
        return sum(c.consolidated for c in self.cells)

    @staticmethod
    def _from(m: Any) -> "Table":
        cells = [
            TableCell(
                c.context, list(c.bins), c.consolidated, c.arm, list(c.offsets), c.value, c.visits, c.consolidated_at_ns,
                {s.arm: (s.pulls, s.mean, s.sd) for s in c.stats},
            )
            for c in m.cells
        ]
        return Table(m.modality, m.contexts, m.arms, _mode_name(m.mode), cells, m)


@dataclass(frozen=True)
class CellEdit:
    """Set a context's entry to ``arm`` (with ``value``, default the arm's mean), or ``clear`` it."""

    context: int
    arm: int = 0
    clear: bool = False
    value: Optional[float] = None


@dataclass(frozen=True)
class TelemetryEvent:
    modality: str
    at_ns: int
    frame: int
    setting: Dict[str, float]
    clamped: bool
    context: int
    arm: int
    readings: Dict[str, float]
    qv: Dict[str, float]
    l3: Optional[Inference]
    l4: Optional[Inference]
    route: Optional[Route]
    detections: List[Inference]
    raw: Any = field(repr=False, compare=False)

    @staticmethod
    def _from(m: Any) -> "TelemetryEvent":
        return TelemetryEvent(
            m.modality, m.at_ns, m.frame, _knobs(m.setting), m.clamped, m.context, m.arm, dict(m.readings), dict(m.qv.metrics),
            Inference._from(m.l3) if m.HasField("l3") else None,
            Inference._from(m.l4) if m.HasField("l4") else None,
            Route._from(m.route) if m.HasField("route") else None,
            [Inference._from(d) for d in m.detections],
            m,
        )


def _mode_name(v: int) -> str:
    return pb.Mode.Name(v).removeprefix("MODE_").lower()


CellLike = Union[CellEdit, Tuple[int, int], Mapping[str, Any]]


def _cell(c: CellLike) -> Any:
    if isinstance(c, tuple):
        c = CellEdit(context=c[0], arm=c[1])
    elif isinstance(c, Mapping):
        c = CellEdit(**c)
    edit = pb.CellEdit(context=c.context, arm=c.arm, clear=c.clear)
    if c.value is not None:
        edit.value = c.value
    return edit


# ------------------------------------------------------------------ the client


class Client:
    """A connection to one daemon. ``token`` is sent with every call (mutations need it when the
    daemon has one; ``atid serve`` logs it). ``credentials``: ``grpc.ssl_channel_credentials(...)``
    for a TLS endpoint; default plaintext. ``timeout`` (s) bounds each unary call."""

    def __init__(
        self,
        address: str = "127.0.0.1:50051",
        token: Optional[str] = None,
        *,
        timeout: float = 10.0,
        credentials: Optional[grpc.ChannelCredentials] = None,
        options: Sequence[Tuple[str, Any]] = (("grpc.max_receive_message_length", 16 << 20),),
    ):
        self.address = address
        self.timeout = timeout
        self._md = (("authorization", f"Bearer {token}"),) if token else ()
        self._channel = grpc.secure_channel(address, credentials, options) if credentials else grpc.insecure_channel(address, options)
        self._decision = rpc.DecisionStub(self._channel)
        self._policy = rpc.PolicyStub(self._channel)
        self._telemetry = rpc.TelemetryStub(self._channel)
        self._escalation = rpc.EscalationStub(self._channel)

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        self._channel.close()

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Blocks until the channel connects, or raises :class:`Unavailable`."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise Unavailable(grpc.StatusCode.UNAVAILABLE, f"no daemon answered at {self.address} within {timeout} s", "connect") from None

    def _call(self, method: str, fn: Any, req: Any) -> Any:
        try:
            return fn(req, timeout=self.timeout, metadata=self._md)
        except grpc.RpcError as e:
            raise _raise(e, method) from None

    # -- Policy

    def modalities(self) -> List[Modality]:
        """Every configured modality: its device, backend, contexts, arms, knobs, L3 model."""
        r = self._call("ListModalities", self._policy.ListModalities, pb.ListModalitiesRequest())
        return [Modality._from(m) for m in r.modalities]

    def table(self, modality: str) -> Table:
        """The modality's lookup table: per context, the entry (or greedy arm) and each arm's statistics."""
        return Table._from(self._call("GetTable", self._policy.GetTable, pb.TableRequest(modality=modality)))

    def put_cells(self, modality: str, cells: Iterable[CellLike]) -> Table:
        """Edits table cells: ``CellEdit``s, ``(context, arm)`` pairs or dicts; returns the new table."""
        req = pb.PutTableRequest(modality=modality, cells=[_cell(c) for c in cells])
        return Table._from(self._call("PutTable", self._policy.PutTable, req))

    def reset_table(self, modality: str) -> Table:
        """Clears the table and the bandit's statistics."""
        return Table._from(self._call("ResetTable", self._policy.ResetTable, pb.TableRequest(modality=modality)))

    def set_mode(self, modality: str, mode: str) -> Modality:
        """``learn`` (L2 explores and consolidates) or ``infer`` (the table only)."""
        value = {"learn": pb.MODE_LEARN, "infer": pb.MODE_INFER}.get(mode)
        if value is None:
            raise ValueError(f"mode must be 'learn' or 'infer', got {mode!r}")
        return Modality._from(self._call("SetMode", self._policy.SetMode, pb.SetModeRequest(modality=modality, mode=value)))

    def consolidate(self, modality: str) -> Tuple[int, Table]:
        """Runs the consolidation rule now: (contexts newly consolidated, the table)."""
        r = self._call("Consolidate", self._policy.Consolidate, pb.TableRequest(modality=modality))
        return r.newly_consolidated, Table._from(r.table)

    def export_table(self, modality: str) -> str:
        """The table as JSON (the format of ``atid table export``)."""
        return self._call("ExportTable", self._policy.ExportTable, pb.TableRequest(modality=modality)).json

    def import_table(self, modality: str, json: str) -> Table:
        return Table._from(self._call("ImportTable", self._policy.ImportTable, pb.ImportTableRequest(modality=modality, json=json)))

    # -- Decision

    def decide(
        self,
        modality: str,
        readings: Mapping[str, float],
        previous: Optional[Mapping[str, float]] = None,
        *,
        frame: Optional[Tuple[int, int, bytes]] = None,
        audio: Optional[Tuple[int, bytes]] = None,
        deadline_ms: float = 0.0,
        rtt_ms: float = 0.0,
    ) -> Decision:
        """One decision for ``readings`` (every signal of the modality, canonical units).

        ``previous``: the setting in force (knob -> value), so slew limits apply from it.
        ``frame``: ``(width, height, rgb8)`` for the camera; ``audio``: ``(sample_rate, pcm_s16le)``
        for the cochlea: adds the QV, L3 and the router's decision."""
        req = pb.DecideRequest(modality=modality, readings=dict(readings), deadline_ms=deadline_ms, rtt_ms=rtt_ms)
        if previous is not None:
            req.previous.CopyFrom(pb.Setting(knobs=[pb.Knob(name=k, value=v) for k, v in previous.items()]))
        if frame is not None:
            w, h, rgb = frame
            req.frame.CopyFrom(pb.Image(width=w, height=h, rgb8=rgb))
        if audio is not None:
            rate, pcm = audio
            req.audio.CopyFrom(pb.Audio(sample_rate=rate, pcm_s16le=pcm))
        return Decision._from(self._call("Decide", self._decision.Decide, req))

    def feedback(self, modality: str, context: int, arm: int, reward: float) -> Tuple[int, float]:
        """Credits a reward to (context, arm): returns its pulls and mean after the update."""
        r = self._call("Feedback", self._decision.Feedback, pb.FeedbackRequest(modality=modality, context=context, arm=arm, reward=reward))
        return r.pulls, r.mean

    # -- Telemetry

    def telemetry(
        self, modality: Union[None, str, Sequence[str]] = None, *, max_hz: float = 0.0, only_with_qv: bool = False
    ) -> Iterator[TelemetryEvent]:
        """The loop's ticks as they happen (all modalities, one, or a list), until the caller stops
        iterating or the daemon ends the stream."""
        names = [] if modality is None else [modality] if isinstance(modality, str) else list(modality)
        stream = self._telemetry.Subscribe(pb.SubscribeRequest(modalities=names, max_hz=max_hz, only_with_qv=only_with_qv), metadata=self._md)
        try:
            for ev in stream:
                yield TelemetryEvent._from(ev)
        except grpc.RpcError as e:
            if e.code() != grpc.StatusCode.CANCELLED:
                raise _raise(e, "Subscribe") from None
        finally:
            stream.cancel()

    # -- Escalation

    def route(self, uncertainty: float, qv: Mapping[str, float], *, rtt_ms: float = 0.0, deadline_ms: float = 0.0) -> Route:
        """The router's decision for an L3 result computed elsewhere."""
        req = pb.RouteRequest(uncertainty=uncertainty, qv=pb.QualityVector(metrics=dict(qv)), rtt_ms=rtt_ms, deadline_ms=deadline_ms)
        return Route._from(self._call("Route", self._escalation.Route, req))
