"""A Python client for atid, the ATI daemon, over its gRPC control plane.

    from ati_client import Client
    with Client("127.0.0.1:50051", token=None) as ati:
        print([m.name for m in ati.modalities()])
        d = ati.decide("camera", {"lux": 10.0, "acc": 0.5, "gyro": 0.05})
        print(d.setting)          # {'exposure': 0.0333, 'iso': 3200.0}

Errors from the daemon are raised as :class:`AtiError` (a subclass per gRPC status) carrying the
daemon's message, which names the field at fault.
"""
from ._client import (
    AtiError,
    CellEdit,
    Client,
    Decision,
    Inference,
    InvalidArgument,
    Modality,
    NotFound,
    PermissionDenied,
    Route,
    Table,
    TableCell,
    TelemetryEvent,
    Unauthenticated,
    Unavailable,
)

__all__ = [
    "AtiError",
    "CellEdit",
    "Client",
    "Decision",
    "Inference",
    "InvalidArgument",
    "Modality",
    "NotFound",
    "PermissionDenied",
    "Route",
    "Table",
    "TableCell",
    "TelemetryEvent",
    "Unauthenticated",
    "Unavailable",
]
__version__ = "0.1.0"
