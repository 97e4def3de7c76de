"""A stock Open Inference Protocol client (tritonclient[grpc]) against a running ati-l4: ServerLive,
ModelReady, ModelMetadata, and ModelInfer on a real photo, which must come back with its label.

Usage: triton_client.py --url HOST:PORT --image PHOTO --expect LABEL_PREFIX
"""
import argparse
import json
import sys

import numpy as np
import tritonclient.grpc as grpcclient
from PIL import Image


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--image", required=True)
    ap.add_argument("--expect", required=True)
    a = ap.parse_args()
    c = grpcclient.InferenceServerClient(url=a.url)
    if not c.is_server_live():
        sys.exit("FAILED: server not live")
    if not c.is_model_ready("imagenet-l4"):
        sys.exit("FAILED: imagenet-l4 not ready")
    md = c.get_model_metadata("imagenet-l4", as_json=True)
    inputs = {t["name"]: t for t in md["inputs"]}
    outputs = {t["name"] for t in md["outputs"]}
    if inputs.get("image", {}).get("datatype") != "UINT8" or not {"label", "confidence", "class_id"} <= outputs:
        sys.exit(f"FAILED: metadata {md}")
    img = np.asarray(Image.open(a.image).convert("RGB"), dtype=np.uint8)[None, ...]
    inp = grpcclient.InferInput("image", list(img.shape), "UINT8")
    inp.set_data_from_numpy(img)
    res = c.infer("imagenet-l4", [inp], outputs=[grpcclient.InferRequestedOutput(n) for n in ["label", "class_id", "confidence"]])
    label = res.as_numpy("label")[0].decode()
    conf = float(res.as_numpy("confidence")[0])
    cls = int(res.as_numpy("class_id")[0])
    if not label.startswith(a.expect) or not 0.0 < conf <= 1.0:
        sys.exit(f"FAILED: top-1 {label!r} ({conf:.3f}), expected {a.expect!r}")
    # A malformed request is refused with INVALID_ARGUMENT, and the server goes on serving.
    bad = grpcclient.InferInput("image", [1, 4, 4, 3], "FP32")
    bad.set_data_from_numpy(np.zeros((1, 4, 4, 3), dtype=np.float32))
    try:
        c.infer("imagenet-l4", [bad])
        sys.exit("FAILED: an FP32 image was accepted")
    except grpcclient.InferenceServerException as e:
        if "INVALID_ARGUMENT" not in str(e.status()):
            sys.exit(f"FAILED: bad input gave {e.status()}: {e.message()}")
    print(json.dumps({"label": label, "class_id": cls, "confidence": round(conf, 4), "inputs": md["inputs"], "platform": md["platform"]}))


if __name__ == "__main__":
    main()
