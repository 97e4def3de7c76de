"""Drives every ati.v1 RPC of a running atid through stubs generated from proto/ by grpcio-tools,
plus grpc.health.v1 and server reflection through the stock grpcio-health-checking and
grpcio-reflection clients.

Usage: grpc_client.py --grpc HOST:PORT --token TOKEN
Exits non-zero with a message on the first failed expectation; prints a JSON summary on success.
"""
import argparse
import importlib
import json
import math
import sys
import tempfile
from pathlib import Path

import grpc
from grpc_tools import protoc

MD_OK = None  # set in main: (("authorization", "Bearer <token>"),)


def generate(proto_root: Path, out: Path):
    """Generates Python stubs for ati/v1/ati.proto into `out` with the stock protoc plugin."""
    import grpc_tools

    include = Path(grpc_tools.__file__).parent / "_proto"
    rc = protoc.main(["protoc", f"-I{proto_root}", f"-I{include}", f"--python_out={out}", f"--grpc_python_out={out}", "ati/v1/ati.proto"])
    if rc != 0:
        sys.exit(f"protoc failed with {rc}")
    sys.path.insert(0, str(out))
    return importlib.import_module("ati.v1.ati_pb2"), importlib.import_module("ati.v1.ati_pb2_grpc")


def expect(cond, what):
    if not cond:
        sys.exit(f"FAILED: {what}")


def expect_code(fn, code, what, field=None):
    try:
        fn()
    except grpc.RpcError as e:
        expect(e.code() == code, f"{what}: expected {code}, got {e.code()} ({e.details()})")
        if field:
            expect(field in e.details(), f"{what}: the message should name `{field}`: {e.details()}")
        return e.details()
    sys.exit(f"FAILED: {what}: expected {code}, the call succeeded")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grpc", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--proto-root", default=str(Path(__file__).resolve().parents[2] / "proto"))
    a = ap.parse_args()
    pb, rpc = generate(Path(a.proto_root), Path(tempfile.mkdtemp(prefix="ati-stubs-")))
    md = (("authorization", f"Bearer {a.token}"),)
    ch = grpc.insecure_channel(a.grpc)
    grpc.channel_ready_future(ch).result(timeout=30)
    summary = {}

    # grpc.health.v1: overall and per service.
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    health = health_pb2_grpc.HealthStub(ch)
    for svc in ["", "ati.v1.Decision", "ati.v1.Policy", "ati.v1.Telemetry", "ati.v1.Escalation"]:
        r = health.Check(health_pb2.HealthCheckRequest(service=svc), timeout=5)
        expect(r.status == health_pb2.HealthCheckResponse.SERVING, f"health `{svc}` is {r.status}")
    summary["health"] = "SERVING"

    # Server reflection lists our services.
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

    services = set(ProtoReflectionDescriptorDatabase(ch).get_services())
    for s in ["ati.v1.Decision", "ati.v1.Policy", "ati.v1.Telemetry", "ati.v1.Escalation", "grpc.health.v1.Health"]:
        expect(s in services, f"reflection lacks {s}: {sorted(services)}")
    summary["reflection"] = sorted(services)

    policy = rpc.PolicyStub(ch)
    decision = rpc.DecisionStub(ch)
    telemetry = rpc.TelemetryStub(ch)

    # Policy: reads are open on loopback.
    mods = policy.ListModalities(pb.ListModalitiesRequest(), timeout=5).modalities
    expect([m.name for m in mods] == ["camera", "imu", "cochlea"], f"modalities: {[m.name for m in mods]}")
    imu = mods[1]
    expect(imu.contexts == 5 and imu.arms == 5 and list(imu.knobs) == ["gain"] and not imu.l3, f"imu info: {imu}")
    expect(imu.backend == "sim_imu" and imu.payload == "none", f"imu backend: {imu.backend}/{imu.payload}")
    cam = mods[0]
    expect(cam.contexts == 25 and cam.arms == 9 and cam.l3, f"camera info: {cam}")
    expect(cam.backend == "sim_camera" and cam.payload == "image" and abs(cam.rate_hz - 30.0) < 0.01, f"camera backend: {cam.backend} {cam.rate_hz} Hz")
    coch = mods[2]
    expect(coch.backend == "scenario" and coch.payload == "audio" and abs(coch.rate_hz - 100.0) < 0.01 and coch.l3, f"cochlea info: {coch}")
    expect(set(coch.signals) == {"peak", "noise", "speech"} and coch.arms == 25, f"cochlea signals/arms: {coch.signals} {coch.arms}")
    expect(set(cam.signals) == {"lux", "acc", "gyro"}, f"signals {cam.signals}")
    t = policy.GetTable(pb.TableRequest(modality="camera"), timeout=5)
    expect(len(t.cells) == 25 and t.arms == 9, f"table shape {len(t.cells)}×{t.arms}")

    # Decision: unary. Dark and still → long exposure; L1 reports what it clamped.
    readings = {"lux": 10.0, "acc": 0.5, "gyro": 0.05}
    d = decision.Decide(pb.DecideRequest(modality="camera", readings=readings), timeout=5)
    knobs = {k.name: k for k in d.setting.knobs}
    expect(set(knobs) >= {"exposure", "iso"}, f"setting knobs {list(knobs)}")
    expect(0 < knobs["exposure"].value <= 0.25 and 50 <= knobs["iso"].value <= 3200, f"setting {d.setting}")
    expect(0 <= d.context < 25 and 0 <= d.arm < 9 and 0 < d.propensity <= 1, f"choice {d.context}/{d.arm}/{d.propensity}")
    summary["decide"] = {"exposure_s": knobs["exposure"].value, "iso": knobs["iso"].value, "context": d.context, "arm": d.arm}

    # Decision with a frame: QV, L3 and the router's four conditions.
    w, h = 64, 48
    rgb = bytes((x * 4 + y) % 256 for y in range(h) for x in range(w) for _ in range(3))
    prev = pb.Setting(knobs=[pb.Knob(name="exposure", value=0.01), pb.Knob(name="iso", value=400)])
    d = decision.Decide(pb.DecideRequest(modality="camera", readings=readings, previous=prev, frame=pb.Image(width=w, height=h, rgb8=rgb)), timeout=10)
    expect("laplacian_var" in d.qv.metrics and "mean_luminance" in d.qv.metrics, f"qv {dict(d.qv.metrics)}")
    expect(d.l3.label != "" and 0 <= d.l3.confidence <= 1, f"l3 {d.l3}")
    expect(d.route.route != pb.ROUTE_UNSPECIFIED, f"route {d.route}")
    summary["decide_frame"] = {"label": d.l3.label, "confidence": round(d.l3.confidence, 4), "route": pb.Route.Name(d.route.route)}

    # The IMU modality decides its filter gain from motion readings; a crash-level reading is an e-stop.
    d = decision.Decide(pb.DecideRequest(modality="imu", readings={"acc": 0.1, "gyro": 0.05}), timeout=5)
    gain = next(k for k in d.setting.knobs if k.name == "gain")
    expect(0.005 <= gain.value <= 1.0 and not d.violations, f"imu decision {d}")
    d = decision.Decide(pb.DecideRequest(modality="imu", readings={"acc": 200.0, "gyro": 0.05}), timeout=5)
    expect(list(d.violations) == ["acc"], f"imu e-stop: {d.violations}")
    summary["imu_gain"] = gain.value

    # The cochlea decides gain and suppression from level readings; with audio it also spots the
    # keyword (the shipped "yes" recording, as 16-bit little-endian PCM).
    import wave
    with wave.open(str(Path(__file__).resolve().parents[2] / "data" / "audio" / "tflm_yes_1000ms.wav")) as wf:
        expect(wf.getframerate() == 16000 and wf.getsampwidth() == 2 and wf.getnchannels() == 1, "yes.wav is 16 kHz mono 16-bit")
        pcm = wf.readframes(wf.getnframes())
    levels = {"peak": -12.0, "noise": -60.0, "speech": -24.0}
    d = decision.Decide(pb.DecideRequest(modality="cochlea", readings=levels, audio=pb.Audio(sample_rate=16000, pcm_s16le=pcm)), timeout=10)
    knobs = {k.name: k.value for k in d.setting.knobs}
    expect(set(knobs) == {"gain", "ns"} and knobs["gain"] <= -1.0 - levels["peak"], f"cochlea setting {knobs} (clipping bound: gain <= -1 dBFS - peak)")
    expect("rms" in d.qv.metrics and "snr" in d.qv.metrics and "clipping_ratio" in d.qv.metrics, f"cochlea qv {dict(d.qv.metrics)}")
    expect(d.l3.label == "yes" and d.l3.confidence > 0.5, f"cochlea L3 {d.l3}")
    expect([x.label for x in d.detections] == ["yes"], f"cochlea detections {list(d.detections)}")
    summary["cochlea"] = {"gain_db": knobs["gain"], "ns": knobs["ns"], "label": d.l3.label, "confidence": round(d.l3.confidence, 3)}
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="cochlea", readings=levels, frame=pb.Image(width=1, height=1, rgb8=b"abc")), timeout=5), grpc.StatusCode.INVALID_ARGUMENT, "a frame for the cochlea", "payload")
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="cochlea", readings=levels, audio=pb.Audio(sample_rate=16000, pcm_s16le=b"abc")), timeout=5), grpc.StatusCode.INVALID_ARGUMENT, "odd PCM bytes", "audio.pcm_s16le")
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="cochlea", readings=levels, audio=pb.Audio(sample_rate=8000, pcm_s16le=pcm)), timeout=5), grpc.StatusCode.INVALID_ARGUMENT, "8 kHz audio", "payload")

    # Bad requests: INVALID_ARGUMENT naming the field.
    iv = grpc.StatusCode.INVALID_ARGUMENT
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="sonar", readings=readings), timeout=5), iv, "unknown modality", "modality")
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="camera", readings={**readings, "lux": math.nan}), timeout=5), iv, "NaN reading", "readings.lux")
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="camera", readings={"lux": 10.0}), timeout=5), iv, "missing reading", "readings.acc")
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality="camera", readings=readings, frame=pb.Image(width=4, height=4, rgb8=b"x")), timeout=5), iv, "short frame", "frame.rgb8")

    # Hostile inputs: each refused with a status naming the cause; the daemon serves on. A request
    # the server cannot parse is INTERNAL, as gRPC's status-code table says for a request proto
    # that does not parse.
    raw = ch.unary_unary("/ati.v1.Decision/Decide", request_serializer=lambda b: b, response_deserializer=lambda b: b)
    big = pb.DecideRequest(modality="camera", readings=readings, frame=pb.Image(width=2000, height=1000, rgb8=bytes(6_000_000)))
    # tonic answers OUT_OF_RANGE here (gRPC's table suggests RESOURCE_EXHAUSTED); the message says why.
    d_big = expect_code(lambda: decision.Decide(big, timeout=10), grpc.StatusCode.OUT_OF_RANGE, "a 6 MB request over the 4 MiB limit")
    expect("limit is: 4194304" in d_big, f"the message names the limit: {d_big}")
    internal = grpc.StatusCode.INTERNAL
    d_utf8 = expect_code(lambda: raw(b"\x0a\x02\xff\xfe", timeout=5), internal, "a modality name that is not UTF-8")
    expect("UTF-8" in d_utf8 or "utf-8" in d_utf8.lower(), f"the message says why: {d_utf8}")
    # 200 nested groups under an unknown field number: past prost's recursion limit of 100.
    d_deep = expect_code(lambda: raw(b"\x7b" * 200, timeout=5), internal, "200 nested groups")
    expect("recursion" in d_deep, f"the message says why: {d_deep}")
    expect_code(lambda: raw(b"\x0a\x10ab", timeout=5), internal, "a length past the end")
    name = "\u00e9" * 40_000
    expect_code(lambda: decision.Decide(pb.DecideRequest(modality=name, readings=readings), timeout=5), iv, "an 80 kB modality name", "modality")
    expect(decision.Decide(pb.DecideRequest(modality="camera", readings=readings), timeout=5).propensity > 0, "Decide after the hostile inputs")

    # DecideStream: the stream remembers the last setting, so a jump in light is slew-limited.
    def reqs():
        for lux in [150.0, 150.0, 5.0, 5.0]:
            yield pb.DecideRequest(modality="camera", readings={**readings, "lux": lux})

    replies = list(decision.DecideStream(reqs(), timeout=10))
    expect(len(replies) == 4, f"stream replies {len(replies)}")
    summary["stream_exposure_s"] = [next(k.value for k in r.setting.knobs if k.name == "exposure") for r in replies]

    # Feedback is a mutation: refused without the token, accepted with it.
    fb = pb.FeedbackRequest(modality="camera", context=d.context, arm=d.arm, reward=0.7)
    expect_code(lambda: decision.Feedback(fb, timeout=5), grpc.StatusCode.UNAUTHENTICATED, "Feedback without a token")
    expect_code(lambda: decision.Feedback(fb, timeout=5, metadata=(("authorization", "Bearer wrong"),)), grpc.StatusCode.PERMISSION_DENIED, "Feedback with a wrong token")
    r = decision.Feedback(fb, timeout=5, metadata=md)
    expect(r.pulls >= 1, f"feedback pulls {r.pulls}")
    expect_code(lambda: decision.Feedback(pb.FeedbackRequest(modality="camera", context=99, arm=0, reward=0.5), timeout=5, metadata=md), iv, "context out of range", "context")

    # PutTable: unauthenticated mutation rejected; then an edit, visible in GetTable.
    edit = pb.PutTableRequest(modality="camera", cells=[pb.CellEdit(context=7, arm=5, value=0.42)])
    expect_code(lambda: policy.PutTable(edit, timeout=5), grpc.StatusCode.UNAUTHENTICATED, "PutTable without a token")
    t = policy.PutTable(edit, timeout=5, metadata=md)
    c7 = t.cells[7]
    expect(c7.consolidated and c7.arm == 5 and abs(c7.value - 0.42) < 1e-9, f"cell 7 after edit: {c7}")
    expect(policy.GetTable(pb.TableRequest(modality="camera"), timeout=5).cells[7].arm == 5, "edit visible in GetTable")
    expect_code(lambda: policy.PutTable(pb.PutTableRequest(modality="camera", cells=[pb.CellEdit(context=25, arm=0)]), timeout=5, metadata=md), iv, "context out of range", "cells[0].context")
    expect_code(lambda: policy.PutTable(pb.PutTableRequest(modality="camera", cells=[pb.CellEdit(context=0, arm=9)]), timeout=5, metadata=md), iv, "arm out of range", "cells[0].arm")

    # Export / import round trip, and a table of the wrong shape refused.
    js = policy.ExportTable(pb.TableRequest(modality="camera"), timeout=5).json
    exported = json.loads(js)
    expect(exported["contexts"] == 25 and exported["entries"][7]["arm"] == 5, "export holds the edit")
    policy.ResetTable(pb.TableRequest(modality="camera"), timeout=5, metadata=md)
    expect(not policy.GetTable(pb.TableRequest(modality="camera"), timeout=5).cells[7].consolidated, "reset cleared cell 7")
    t = policy.ImportTable(pb.ImportTableRequest(modality="camera", json=js), timeout=5, metadata=md)
    expect(t.cells[7].arm == 5 and t.cells[7].consolidated, "import restored cell 7")
    bad = dict(exported, contexts=3, entries=exported["entries"][:3])
    expect_code(lambda: policy.ImportTable(pb.ImportTableRequest(modality="camera", json=json.dumps(bad)), timeout=5, metadata=md), iv, "wrong shape", "json")
    expect_code(lambda: policy.ImportTable(pb.ImportTableRequest(modality="camera", json="{not json"), timeout=5, metadata=md), iv, "garbage JSON", "json")

    # Mode switch and consolidation.
    i = policy.SetMode(pb.SetModeRequest(modality="camera", mode=pb.MODE_INFER), timeout=5, metadata=md)
    expect(i.mode == pb.MODE_INFER, f"mode {i.mode}")
    d = decision.Decide(pb.DecideRequest(modality="camera", readings=readings), timeout=5)
    expect(d.propensity == 1.0, f"infer mode is deterministic: propensity {d.propensity}")
    expect_code(lambda: policy.SetMode(pb.SetModeRequest(modality="camera", mode=pb.MODE_UNSPECIFIED), timeout=5, metadata=md), iv, "unspecified mode", "mode")
    policy.SetMode(pb.SetModeRequest(modality="camera", mode=pb.MODE_LEARN), timeout=5, metadata=md)
    c = policy.Consolidate(pb.TableRequest(modality="camera"), timeout=5, metadata=md)
    expect(len(c.table.cells) == 25, "consolidate returns the table")
    summary["consolidated_after"] = sum(1 for x in c.table.cells if x.consolidated)

    # Escalation: the paper's escalate(payload, budget) against the daemon's L4 (local by default).
    from PIL import Image

    esc = rpc.EscalationStub(ch)
    photo = Image.open(Path(a.proto_root).parent / "data/scenes/orange.jpg").convert("RGB")
    img = pb.Image(width=photo.width, height=photo.height, rgb8=photo.tobytes())
    r = esc.Escalate(pb.EscalateRequest(image=img, scene=1, deadline_ms=10_000, ttl_ms=10_000, rtt_ms=1), timeout=30)
    expect(r.advised and r.label.startswith("orange") and 0 < r.confidence <= 1 and r.answered_ns >= r.origin_ns > 0, f"escalate: {r}")
    summary["escalate"] = {"label": r.label, "confidence": round(r.confidence, 3)}
    r = esc.Escalate(pb.EscalateRequest(image=img, scene=1, deadline_ms=1_000, ttl_ms=10_000, rtt_ms=2_000), timeout=30)
    expect(not r.advised and r.no_advice == pb.NO_ADVICE_INFEASIBLE, f"infeasible escalate: {r}")
    expect_code(lambda: esc.Escalate(pb.EscalateRequest(image=pb.Image(width=4, height=4, rgb8=b"x")), timeout=5), iv, "bad image", "image")
    sharp = pb.QualityVector(metrics={"laplacian_var": 500.0, "mean_luminance": 0.4})
    expect(esc.Route(pb.RouteRequest(uncertainty=0.9, qv=sharp), timeout=5).route == pb.ROUTE_ESCALATE, "route escalate")
    expect(esc.Route(pb.RouteRequest(uncertainty=0.1, qv=sharp), timeout=5).route == pb.ROUTE_LOCAL, "route local")
    blurred = pb.QualityVector(metrics={"laplacian_var": 5.0})
    d = esc.Route(pb.RouteRequest(uncertainty=0.9, qv=blurred), timeout=5)
    expect(d.route == pb.ROUTE_RESAMPLE and not d.quality_ok, f"route resample {d}")
    d = esc.Route(pb.RouteRequest(uncertainty=0.9, qv=sharp, deadline_ms=500), timeout=5)
    expect(d.route == pb.ROUTE_LOCAL and not d.deadline_ok, f"route with an infeasible deadline {d}")
    expect_code(lambda: esc.Route(pb.RouteRequest(uncertainty=2.0), timeout=5), iv, "uncertainty out of range", "uncertainty")
    expect_code(lambda: esc.Route(pb.RouteRequest(uncertainty=0.5, qv=pb.QualityVector(metrics={"nope": 1.0})), timeout=5), iv, "unknown metric", "qv.nope")

    # Telemetry: a few live events with settings, some with a QV.
    n, with_qv = 0, 0
    for e in telemetry.Subscribe(pb.SubscribeRequest(modalities=["camera"], max_hz=0), timeout=20):
        expect(e.modality == "camera" and len(e.setting.knobs) >= 2, f"event {e}")
        expect(set(e.readings) == {"lux", "acc", "gyro"}, f"event readings {dict(e.readings)}")
        n += 1
        with_qv += bool(e.qv.metrics)
        if with_qv >= 3:
            break
    expect(with_qv >= 3, f"telemetry: {n} events, {with_qv} with QV")
    expect_code(lambda: next(telemetry.Subscribe(pb.SubscribeRequest(modalities=["nope"]), timeout=5)), iv, "telemetry for an unknown modality", "modality")
    summary["telemetry_events"] = n
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
