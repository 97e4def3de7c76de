from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Mode(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    MODE_UNSPECIFIED: _ClassVar[Mode]
    MODE_LEARN: _ClassVar[Mode]
    MODE_INFER: _ClassVar[Mode]

class Route(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    ROUTE_UNSPECIFIED: _ClassVar[Route]
    ROUTE_LOCAL: _ClassVar[Route]
    ROUTE_ESCALATE: _ClassVar[Route]
    ROUTE_RESAMPLE: _ClassVar[Route]

class NoAdvice(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
    __slots__ = ()
    NO_ADVICE_UNSPECIFIED: _ClassVar[NoAdvice]
    NO_ADVICE_NO_L4: _ClassVar[NoAdvice]
    NO_ADVICE_INFEASIBLE: _ClassVar[NoAdvice]
    NO_ADVICE_LATE: _ClassVar[NoAdvice]
    NO_ADVICE_L4_DOWN: _ClassVar[NoAdvice]
    NO_ADVICE_L4_ERROR: _ClassVar[NoAdvice]
MODE_UNSPECIFIED: Mode
MODE_LEARN: Mode
MODE_INFER: Mode
ROUTE_UNSPECIFIED: Route
ROUTE_LOCAL: Route
ROUTE_ESCALATE: Route
ROUTE_RESAMPLE: Route
NO_ADVICE_UNSPECIFIED: NoAdvice
NO_ADVICE_NO_L4: NoAdvice
NO_ADVICE_INFEASIBLE: NoAdvice
NO_ADVICE_LATE: NoAdvice
NO_ADVICE_L4_DOWN: NoAdvice
NO_ADVICE_L4_ERROR: NoAdvice

class Knob(_message.Message):
    __slots__ = ("name", "value", "index", "unit")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    INDEX_FIELD_NUMBER: _ClassVar[int]
    UNIT_FIELD_NUMBER: _ClassVar[int]
    name: str
    value: float
    index: int
    unit: str
    def __init__(self, name: _Optional[str] = ..., value: _Optional[float] = ..., index: _Optional[int] = ..., unit: _Optional[str] = ...) -> None: ...

class Setting(_message.Message):
    __slots__ = ("knobs",)
    KNOBS_FIELD_NUMBER: _ClassVar[int]
    knobs: _containers.RepeatedCompositeFieldContainer[Knob]
    def __init__(self, knobs: _Optional[_Iterable[_Union[Knob, _Mapping]]] = ...) -> None: ...

class QualityVector(_message.Message):
    __slots__ = ("metrics",)
    class MetricsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    METRICS_FIELD_NUMBER: _ClassVar[int]
    metrics: _containers.ScalarMap[str, float]
    def __init__(self, metrics: _Optional[_Mapping[str, float]] = ...) -> None: ...

class RouteDecision(_message.Message):
    __slots__ = ("route", "uncertain", "quality_ok", "deadline_ok", "benefit_ok")
    ROUTE_FIELD_NUMBER: _ClassVar[int]
    UNCERTAIN_FIELD_NUMBER: _ClassVar[int]
    QUALITY_OK_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_OK_FIELD_NUMBER: _ClassVar[int]
    BENEFIT_OK_FIELD_NUMBER: _ClassVar[int]
    route: Route
    uncertain: bool
    quality_ok: bool
    deadline_ok: bool
    benefit_ok: bool
    def __init__(self, route: _Optional[_Union[Route, str]] = ..., uncertain: _Optional[bool] = ..., quality_ok: _Optional[bool] = ..., deadline_ok: _Optional[bool] = ..., benefit_ok: _Optional[bool] = ...) -> None: ...

class Inference(_message.Message):
    __slots__ = ("label", "class_id", "confidence", "uncertainty", "latency_ms")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    CLASS_ID_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    UNCERTAINTY_FIELD_NUMBER: _ClassVar[int]
    LATENCY_MS_FIELD_NUMBER: _ClassVar[int]
    label: str
    class_id: int
    confidence: float
    uncertainty: float
    latency_ms: float
    def __init__(self, label: _Optional[str] = ..., class_id: _Optional[int] = ..., confidence: _Optional[float] = ..., uncertainty: _Optional[float] = ..., latency_ms: _Optional[float] = ...) -> None: ...

class Image(_message.Message):
    __slots__ = ("width", "height", "rgb8")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RGB8_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    rgb8: bytes
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., rgb8: _Optional[bytes] = ...) -> None: ...

class Audio(_message.Message):
    __slots__ = ("sample_rate", "pcm_s16le")
    SAMPLE_RATE_FIELD_NUMBER: _ClassVar[int]
    PCM_S16LE_FIELD_NUMBER: _ClassVar[int]
    sample_rate: int
    pcm_s16le: bytes
    def __init__(self, sample_rate: _Optional[int] = ..., pcm_s16le: _Optional[bytes] = ...) -> None: ...

class DecideRequest(_message.Message):
    __slots__ = ("modality", "readings", "previous", "frame", "deadline_ms", "rtt_ms", "audio")
    class ReadingsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    READINGS_FIELD_NUMBER: _ClassVar[int]
    PREVIOUS_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MS_FIELD_NUMBER: _ClassVar[int]
    RTT_MS_FIELD_NUMBER: _ClassVar[int]
    AUDIO_FIELD_NUMBER: _ClassVar[int]
    modality: str
    readings: _containers.ScalarMap[str, float]
    previous: Setting
    frame: Image
    deadline_ms: float
    rtt_ms: float
    audio: Audio
    def __init__(self, modality: _Optional[str] = ..., readings: _Optional[_Mapping[str, float]] = ..., previous: _Optional[_Union[Setting, _Mapping]] = ..., frame: _Optional[_Union[Image, _Mapping]] = ..., deadline_ms: _Optional[float] = ..., rtt_ms: _Optional[float] = ..., audio: _Optional[_Union[Audio, _Mapping]] = ...) -> None: ...

class DecideResponse(_message.Message):
    __slots__ = ("modality", "at_ns", "context", "arm", "propensity", "from_table", "baseline", "setting", "clamped", "clamp_reasons", "violations", "qv", "l3", "route", "detections")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    AT_NS_FIELD_NUMBER: _ClassVar[int]
    CONTEXT_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    PROPENSITY_FIELD_NUMBER: _ClassVar[int]
    FROM_TABLE_FIELD_NUMBER: _ClassVar[int]
    BASELINE_FIELD_NUMBER: _ClassVar[int]
    SETTING_FIELD_NUMBER: _ClassVar[int]
    CLAMPED_FIELD_NUMBER: _ClassVar[int]
    CLAMP_REASONS_FIELD_NUMBER: _ClassVar[int]
    VIOLATIONS_FIELD_NUMBER: _ClassVar[int]
    QV_FIELD_NUMBER: _ClassVar[int]
    L3_FIELD_NUMBER: _ClassVar[int]
    ROUTE_FIELD_NUMBER: _ClassVar[int]
    DETECTIONS_FIELD_NUMBER: _ClassVar[int]
    modality: str
    at_ns: int
    context: int
    arm: int
    propensity: float
    from_table: bool
    baseline: Setting
    setting: Setting
    clamped: bool
    clamp_reasons: _containers.RepeatedScalarFieldContainer[str]
    violations: _containers.RepeatedScalarFieldContainer[str]
    qv: QualityVector
    l3: Inference
    route: RouteDecision
    detections: _containers.RepeatedCompositeFieldContainer[Inference]
    def __init__(self, modality: _Optional[str] = ..., at_ns: _Optional[int] = ..., context: _Optional[int] = ..., arm: _Optional[int] = ..., propensity: _Optional[float] = ..., from_table: _Optional[bool] = ..., baseline: _Optional[_Union[Setting, _Mapping]] = ..., setting: _Optional[_Union[Setting, _Mapping]] = ..., clamped: _Optional[bool] = ..., clamp_reasons: _Optional[_Iterable[str]] = ..., violations: _Optional[_Iterable[str]] = ..., qv: _Optional[_Union[QualityVector, _Mapping]] = ..., l3: _Optional[_Union[Inference, _Mapping]] = ..., route: _Optional[_Union[RouteDecision, _Mapping]] = ..., detections: _Optional[_Iterable[_Union[Inference, _Mapping]]] = ...) -> None: ...

class FeedbackRequest(_message.Message):
    __slots__ = ("modality", "context", "arm", "reward")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    CONTEXT_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    REWARD_FIELD_NUMBER: _ClassVar[int]
    modality: str
    context: int
    arm: int
    reward: float
    def __init__(self, modality: _Optional[str] = ..., context: _Optional[int] = ..., arm: _Optional[int] = ..., reward: _Optional[float] = ...) -> None: ...

class FeedbackResponse(_message.Message):
    __slots__ = ("pulls", "mean")
    PULLS_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    pulls: int
    mean: float
    def __init__(self, pulls: _Optional[int] = ..., mean: _Optional[float] = ...) -> None: ...

class ListModalitiesRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ContextDim(_message.Message):
    __slots__ = ("name", "signals", "edges")
    NAME_FIELD_NUMBER: _ClassVar[int]
    SIGNALS_FIELD_NUMBER: _ClassVar[int]
    EDGES_FIELD_NUMBER: _ClassVar[int]
    name: str
    signals: _containers.RepeatedScalarFieldContainer[str]
    edges: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, name: _Optional[str] = ..., signals: _Optional[_Iterable[str]] = ..., edges: _Optional[_Iterable[float]] = ...) -> None: ...

class Arm(_message.Message):
    __slots__ = ("id", "offsets")
    ID_FIELD_NUMBER: _ClassVar[int]
    OFFSETS_FIELD_NUMBER: _ClassVar[int]
    id: int
    offsets: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, id: _Optional[int] = ..., offsets: _Optional[_Iterable[int]] = ...) -> None: ...

class ModalityInfo(_message.Message):
    __slots__ = ("name", "device", "mode", "contexts", "arms", "consolidated", "signals", "knobs", "dims", "arm_list", "strategy", "l3", "frames", "backend", "rate_hz", "payload", "l3_model")
    NAME_FIELD_NUMBER: _ClassVar[int]
    DEVICE_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    CONTEXTS_FIELD_NUMBER: _ClassVar[int]
    ARMS_FIELD_NUMBER: _ClassVar[int]
    CONSOLIDATED_FIELD_NUMBER: _ClassVar[int]
    SIGNALS_FIELD_NUMBER: _ClassVar[int]
    KNOBS_FIELD_NUMBER: _ClassVar[int]
    DIMS_FIELD_NUMBER: _ClassVar[int]
    ARM_LIST_FIELD_NUMBER: _ClassVar[int]
    STRATEGY_FIELD_NUMBER: _ClassVar[int]
    L3_FIELD_NUMBER: _ClassVar[int]
    FRAMES_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    RATE_HZ_FIELD_NUMBER: _ClassVar[int]
    PAYLOAD_FIELD_NUMBER: _ClassVar[int]
    L3_MODEL_FIELD_NUMBER: _ClassVar[int]
    name: str
    device: str
    mode: Mode
    contexts: int
    arms: int
    consolidated: int
    signals: _containers.RepeatedScalarFieldContainer[str]
    knobs: _containers.RepeatedScalarFieldContainer[str]
    dims: _containers.RepeatedCompositeFieldContainer[ContextDim]
    arm_list: _containers.RepeatedCompositeFieldContainer[Arm]
    strategy: str
    l3: bool
    frames: int
    backend: str
    rate_hz: float
    payload: str
    l3_model: str
    def __init__(self, name: _Optional[str] = ..., device: _Optional[str] = ..., mode: _Optional[_Union[Mode, str]] = ..., contexts: _Optional[int] = ..., arms: _Optional[int] = ..., consolidated: _Optional[int] = ..., signals: _Optional[_Iterable[str]] = ..., knobs: _Optional[_Iterable[str]] = ..., dims: _Optional[_Iterable[_Union[ContextDim, _Mapping]]] = ..., arm_list: _Optional[_Iterable[_Union[Arm, _Mapping]]] = ..., strategy: _Optional[str] = ..., l3: _Optional[bool] = ..., frames: _Optional[int] = ..., backend: _Optional[str] = ..., rate_hz: _Optional[float] = ..., payload: _Optional[str] = ..., l3_model: _Optional[str] = ...) -> None: ...

class ListModalitiesResponse(_message.Message):
    __slots__ = ("modalities",)
    MODALITIES_FIELD_NUMBER: _ClassVar[int]
    modalities: _containers.RepeatedCompositeFieldContainer[ModalityInfo]
    def __init__(self, modalities: _Optional[_Iterable[_Union[ModalityInfo, _Mapping]]] = ...) -> None: ...

class TableRequest(_message.Message):
    __slots__ = ("modality",)
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    modality: str
    def __init__(self, modality: _Optional[str] = ...) -> None: ...

class ArmStat(_message.Message):
    __slots__ = ("arm", "pulls", "mean", "sd")
    ARM_FIELD_NUMBER: _ClassVar[int]
    PULLS_FIELD_NUMBER: _ClassVar[int]
    MEAN_FIELD_NUMBER: _ClassVar[int]
    SD_FIELD_NUMBER: _ClassVar[int]
    arm: int
    pulls: int
    mean: float
    sd: float
    def __init__(self, arm: _Optional[int] = ..., pulls: _Optional[int] = ..., mean: _Optional[float] = ..., sd: _Optional[float] = ...) -> None: ...

class Cell(_message.Message):
    __slots__ = ("context", "bins", "consolidated", "arm", "offsets", "value", "visits", "consolidated_at_ns", "stats")
    CONTEXT_FIELD_NUMBER: _ClassVar[int]
    BINS_FIELD_NUMBER: _ClassVar[int]
    CONSOLIDATED_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    OFFSETS_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    VISITS_FIELD_NUMBER: _ClassVar[int]
    CONSOLIDATED_AT_NS_FIELD_NUMBER: _ClassVar[int]
    STATS_FIELD_NUMBER: _ClassVar[int]
    context: int
    bins: _containers.RepeatedScalarFieldContainer[int]
    consolidated: bool
    arm: int
    offsets: _containers.RepeatedScalarFieldContainer[int]
    value: float
    visits: int
    consolidated_at_ns: int
    stats: _containers.RepeatedCompositeFieldContainer[ArmStat]
    def __init__(self, context: _Optional[int] = ..., bins: _Optional[_Iterable[int]] = ..., consolidated: _Optional[bool] = ..., arm: _Optional[int] = ..., offsets: _Optional[_Iterable[int]] = ..., value: _Optional[float] = ..., visits: _Optional[int] = ..., consolidated_at_ns: _Optional[int] = ..., stats: _Optional[_Iterable[_Union[ArmStat, _Mapping]]] = ...) -> None: ...

class Table(_message.Message):
    __slots__ = ("modality", "contexts", "arms", "mode", "cells")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    CONTEXTS_FIELD_NUMBER: _ClassVar[int]
    ARMS_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    CELLS_FIELD_NUMBER: _ClassVar[int]
    modality: str
    contexts: int
    arms: int
    mode: Mode
    cells: _containers.RepeatedCompositeFieldContainer[Cell]
    def __init__(self, modality: _Optional[str] = ..., contexts: _Optional[int] = ..., arms: _Optional[int] = ..., mode: _Optional[_Union[Mode, str]] = ..., cells: _Optional[_Iterable[_Union[Cell, _Mapping]]] = ...) -> None: ...

class CellEdit(_message.Message):
    __slots__ = ("context", "arm", "clear", "value")
    CONTEXT_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    CLEAR_FIELD_NUMBER: _ClassVar[int]
    VALUE_FIELD_NUMBER: _ClassVar[int]
    context: int
    arm: int
    clear: bool
    value: float
    def __init__(self, context: _Optional[int] = ..., arm: _Optional[int] = ..., clear: _Optional[bool] = ..., value: _Optional[float] = ...) -> None: ...

class PutTableRequest(_message.Message):
    __slots__ = ("modality", "cells")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    CELLS_FIELD_NUMBER: _ClassVar[int]
    modality: str
    cells: _containers.RepeatedCompositeFieldContainer[CellEdit]
    def __init__(self, modality: _Optional[str] = ..., cells: _Optional[_Iterable[_Union[CellEdit, _Mapping]]] = ...) -> None: ...

class SetModeRequest(_message.Message):
    __slots__ = ("modality", "mode")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    MODE_FIELD_NUMBER: _ClassVar[int]
    modality: str
    mode: Mode
    def __init__(self, modality: _Optional[str] = ..., mode: _Optional[_Union[Mode, str]] = ...) -> None: ...

class ConsolidateResponse(_message.Message):
    __slots__ = ("newly_consolidated", "table")
    NEWLY_CONSOLIDATED_FIELD_NUMBER: _ClassVar[int]
    TABLE_FIELD_NUMBER: _ClassVar[int]
    newly_consolidated: int
    table: Table
    def __init__(self, newly_consolidated: _Optional[int] = ..., table: _Optional[_Union[Table, _Mapping]] = ...) -> None: ...

class TableJson(_message.Message):
    __slots__ = ("json",)
    JSON_FIELD_NUMBER: _ClassVar[int]
    json: str
    def __init__(self, json: _Optional[str] = ...) -> None: ...

class ImportTableRequest(_message.Message):
    __slots__ = ("modality", "json")
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    JSON_FIELD_NUMBER: _ClassVar[int]
    modality: str
    json: str
    def __init__(self, modality: _Optional[str] = ..., json: _Optional[str] = ...) -> None: ...

class SubscribeRequest(_message.Message):
    __slots__ = ("modalities", "max_hz", "only_with_qv")
    MODALITIES_FIELD_NUMBER: _ClassVar[int]
    MAX_HZ_FIELD_NUMBER: _ClassVar[int]
    ONLY_WITH_QV_FIELD_NUMBER: _ClassVar[int]
    modalities: _containers.RepeatedScalarFieldContainer[str]
    max_hz: float
    only_with_qv: bool
    def __init__(self, modalities: _Optional[_Iterable[str]] = ..., max_hz: _Optional[float] = ..., only_with_qv: _Optional[bool] = ...) -> None: ...

class TelemetryEvent(_message.Message):
    __slots__ = ("modality", "at_ns", "frame", "setting", "clamped", "context", "arm", "qv", "l3", "route", "readings", "l4", "detections")
    class ReadingsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    MODALITY_FIELD_NUMBER: _ClassVar[int]
    AT_NS_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    SETTING_FIELD_NUMBER: _ClassVar[int]
    CLAMPED_FIELD_NUMBER: _ClassVar[int]
    CONTEXT_FIELD_NUMBER: _ClassVar[int]
    ARM_FIELD_NUMBER: _ClassVar[int]
    QV_FIELD_NUMBER: _ClassVar[int]
    L3_FIELD_NUMBER: _ClassVar[int]
    ROUTE_FIELD_NUMBER: _ClassVar[int]
    READINGS_FIELD_NUMBER: _ClassVar[int]
    L4_FIELD_NUMBER: _ClassVar[int]
    DETECTIONS_FIELD_NUMBER: _ClassVar[int]
    modality: str
    at_ns: int
    frame: int
    setting: Setting
    clamped: bool
    context: int
    arm: int
    qv: QualityVector
    l3: Inference
    route: RouteDecision
    readings: _containers.ScalarMap[str, float]
    l4: Inference
    detections: _containers.RepeatedCompositeFieldContainer[Inference]
    def __init__(self, modality: _Optional[str] = ..., at_ns: _Optional[int] = ..., frame: _Optional[int] = ..., setting: _Optional[_Union[Setting, _Mapping]] = ..., clamped: _Optional[bool] = ..., context: _Optional[int] = ..., arm: _Optional[int] = ..., qv: _Optional[_Union[QualityVector, _Mapping]] = ..., l3: _Optional[_Union[Inference, _Mapping]] = ..., route: _Optional[_Union[RouteDecision, _Mapping]] = ..., readings: _Optional[_Mapping[str, float]] = ..., l4: _Optional[_Union[Inference, _Mapping]] = ..., detections: _Optional[_Iterable[_Union[Inference, _Mapping]]] = ...) -> None: ...

class EscalateRequest(_message.Message):
    __slots__ = ("image", "origin_ns", "scene", "deadline_ms", "ttl_ms", "rtt_ms")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_NS_FIELD_NUMBER: _ClassVar[int]
    SCENE_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MS_FIELD_NUMBER: _ClassVar[int]
    TTL_MS_FIELD_NUMBER: _ClassVar[int]
    RTT_MS_FIELD_NUMBER: _ClassVar[int]
    image: Image
    origin_ns: int
    scene: int
    deadline_ms: float
    ttl_ms: float
    rtt_ms: float
    def __init__(self, image: _Optional[_Union[Image, _Mapping]] = ..., origin_ns: _Optional[int] = ..., scene: _Optional[int] = ..., deadline_ms: _Optional[float] = ..., ttl_ms: _Optional[float] = ..., rtt_ms: _Optional[float] = ...) -> None: ...

class EscalateResponse(_message.Message):
    __slots__ = ("advised", "label", "confidence", "origin_ns", "answered_ns", "no_advice", "reason")
    ADVISED_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_NS_FIELD_NUMBER: _ClassVar[int]
    ANSWERED_NS_FIELD_NUMBER: _ClassVar[int]
    NO_ADVICE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    advised: bool
    label: str
    confidence: float
    origin_ns: int
    answered_ns: int
    no_advice: NoAdvice
    reason: str
    def __init__(self, advised: _Optional[bool] = ..., label: _Optional[str] = ..., confidence: _Optional[float] = ..., origin_ns: _Optional[int] = ..., answered_ns: _Optional[int] = ..., no_advice: _Optional[_Union[NoAdvice, str]] = ..., reason: _Optional[str] = ...) -> None: ...

class RouteRequest(_message.Message):
    __slots__ = ("uncertainty", "qv", "rtt_ms", "deadline_ms")
    UNCERTAINTY_FIELD_NUMBER: _ClassVar[int]
    QV_FIELD_NUMBER: _ClassVar[int]
    RTT_MS_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MS_FIELD_NUMBER: _ClassVar[int]
    uncertainty: float
    qv: QualityVector
    rtt_ms: float
    deadline_ms: float
    def __init__(self, uncertainty: _Optional[float] = ..., qv: _Optional[_Union[QualityVector, _Mapping]] = ..., rtt_ms: _Optional[float] = ..., deadline_ms: _Optional[float] = ...) -> None: ...
