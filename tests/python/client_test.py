"""The Python client (clients/python) against a running atid: every call a user makes in the guide.

Usage: client_test.py --grpc HOST:PORT --token TOKEN
Exits non-zero with a message on the first failed expectation; prints a JSON summary on success.
"""
import argparse
import json
import math
import sys

import ati_client
from ati_client import CellEdit, Client


def expect(cond, what):
    if not cond:
        sys.exit(f"FAILED: {what}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--grpc", required=True)
    ap.add_argument("--token", required=True)
    a = ap.parse_args()
    out = {}
    with Client(a.grpc) as anon, Client(a.grpc, token=a.token) as ati:
        ati.wait_ready(30)
        mods = ati.modalities()
        out["modalities"] = [m.name for m in mods]
        expect(out["modalities"] == ["camera", "imu", "cochlea"], f"modalities {out['modalities']}")
        cam = mods[0]
        expect(cam.backend == "sim_camera" and cam.payload == "image" and cam.l3 and cam.contexts == 25, f"camera {cam}")

        readings = {"lux": 10.0, "acc": 0.5, "gyro": 0.05}
        d = ati.decide("camera", readings)
        expect(set(d.setting) >= {"exposure", "iso"} and 0 < d.setting["exposure"] <= 0.25, f"decision {d}")
        expect(d.units.get("exposure") == "s" and 0 < d.propensity <= 1, f"units {d.units}, propensity {d.propensity}")
        d2 = ati.decide("camera", {**readings, "lux": 5000.0}, previous=d.setting)
        expect(d2.setting["exposure"] * d2.setting["iso"] < d.setting["exposure"] * d.setting["iso"], f"brighter light, less exposure x gain: {d.setting} -> {d2.setting}")
        w, h = 64, 48
        rgb = bytes((x * 4 + y) % 256 for y in range(h) for x in range(w) for _ in range(3))
        df = ati.decide("camera", readings, previous=d.setting, frame=(w, h, rgb))
        expect(df.l3 is not None and df.l3.label and df.route is not None and df.route.route in {"local", "escalate", "resample"}, f"frame decision {df}")
        expect("laplacian_var" in df.qv, f"qv {df.qv}")
        out["decide"] = {"setting": d.setting, "label": df.l3.label, "route": df.route.route}

        # Errors are exceptions carrying the daemon's message, which names the field.
        try:
            ati.decide("camera", {**readings, "lux": math.nan})
            sys.exit("FAILED: a NaN reading was accepted")
        except ati_client.InvalidArgument as e:
            expect("readings.lux" in e.message, f"the message names the reading: {e}")
            out["nan_error"] = e.message
        try:
            ati.table("sonar")
            sys.exit("FAILED: an unknown modality was accepted")
        except ati_client.AtiError as e:
            expect("sonar" in e.message, f"the message names the modality: {e}")

        t = ati.table("camera")
        expect(t.contexts == 25 and len(t.cells) == 25 and t.mode in {"learn", "infer"}, f"table {t.contexts} {t.mode}")
        # A mutation without the token is refused; with it, the cell is set, then cleared.
        try:
            anon.put_cells("camera", [CellEdit(context=3, arm=2)])
            sys.exit("FAILED: a table edit without the token was accepted")
        except ati_client.Unauthenticated as e:
            out["unauthenticated"] = e.message
        t = ati.put_cells("camera", [(3, 2)])
        expect(t.cells[3].consolidated and t.cells[3].arm == 2, f"cell 3 after the edit: {t.cells[3]}")
        t = ati.put_cells("camera", [{"context": 3, "clear": True}])
        expect(not t.cells[3].consolidated, f"cell 3 after clearing: {t.cells[3]}")
        js = json.loads(ati.export_table("camera"))
        expect(isinstance(js, dict), "export_table is JSON")

        # Telemetry: an iterator of the loop's ticks.
        seen = []
        for ev in ati.telemetry("camera", max_hz=20):
            seen.append(ev)
            if len(seen) == 5:
                break
        expect(all(ev.modality == "camera" and "exposure" in ev.setting for ev in seen), f"telemetry {seen[:1]}")
        expect([ev.frame for ev in seen] == sorted(ev.frame for ev in seen), "frames in order")
        out["telemetry_frames"] = [ev.frame for ev in seen]
    with Client("127.0.0.1:1", timeout=2) as dead:
        try:
            dead.modalities()
            sys.exit("FAILED: a call to a closed port succeeded")
        except ati_client.Unavailable as e:
            out["unavailable"] = e.code.name
    print(json.dumps(out))


if __name__ == "__main__":
    main()
