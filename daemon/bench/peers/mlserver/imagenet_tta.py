"""`imagenet-l4` as an MLServer model: the peer of `ati-l4` in `atid bench peers`.

The same computation as ATI's `ImagenetL4` (ati-l4-models): EfficientNet-Lite0 over six
test-time-augmented views of each frame (the centre crop of the short side resized to 256, two
opposite 7/8 crops, each also mirrored), softmax per view, the mean, its top class. Input UINT8
[N, H, W, 3] `image`; outputs `label` (BYTES [N]), `class_id` (INT64 [N]), `confidence` (FP32 [N]).

Written to be fast in Python: Pillow's C resampler with a crop box (antialiased bilinear, what ATI's
resampler follows), one onnxruntime run per request over all its views, numpy for the rest.
Settings (`parameters.extra` in model-settings.json): `model` and `labels` paths, `threads`.
"""
import numpy as np
import onnxruntime as ort
from mlserver import MLModel
from mlserver.codecs import NumpyCodec
from mlserver.errors import MLServerError
from mlserver.types import InferenceRequest, InferenceResponse, ResponseOutput
from PIL import Image

INPUT = 224
RESIZE = 256.0


def views(w, h):
    """ATI's `tta_views`: (x, y, side, flip) for the six views."""
    side = min(w, h) * INPUT / RESIZE
    cx, cy = (w - side) / 2.0, (h - side) / 2.0
    small = side * 0.875
    d = side - small
    v = [(cx, cy, side), (cx, cy, small), (cx + d, cy + d, small)]
    return [(x, y, s, f) for f in (False, True) for (x, y, s) in v]


def preprocess(rgb, out):
    """Writes the six views of one HxWx3 uint8 frame into out[6, 3, 224, 224]."""
    img = Image.fromarray(rgb, "RGB")
    h, w = rgb.shape[:2]
    for k, (x, y, s, flip) in enumerate(views(w, h)):
        a = np.asarray(img.resize((INPUT, INPUT), Image.BILINEAR, box=(x, y, x + s, y + s)), dtype=np.float32)
        if flip:
            a = a[:, ::-1]
        out[k] = (a.transpose(2, 0, 1) - 127.0) / 128.0


class ImagenetTta(MLModel):
    async def load(self) -> bool:
        extra = (self.settings.parameters.extra or {}) if self.settings.parameters else {}
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(extra.get("threads", 2))
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self.session = ort.InferenceSession(extra["model"], so, providers=["CPUExecutionProvider"])
        self.input = self.session.get_inputs()[0].name
        with open(extra["labels"]) as f:
            self.labels = [line.rstrip("\n") for line in f if line.strip()]
        return True

    async def predict(self, payload: InferenceRequest) -> InferenceResponse:
        image = next((i for i in payload.inputs if i.name == "image"), None)
        if image is None or image.datatype != "UINT8":
            raise MLServerError("input `image` (UINT8 [N,H,W,3]) is missing", status_code=400)
        frames = NumpyCodec.decode_input(image)
        if frames.ndim != 4 or frames.shape[3] != 3:
            raise MLServerError(f"input `image`: shape {list(frames.shape)} (expected [N,H,W,3])", status_code=400)
        n = frames.shape[0]
        batch = np.empty((n * 6, 3, INPUT, INPUT), np.float32)
        for i in range(n):
            preprocess(np.ascontiguousarray(frames[i]), batch[i * 6 : (i + 1) * 6])
        logits = self.session.run(None, {self.input: batch})[0]
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        p = (e / e.sum(axis=1, keepdims=True)).reshape(n, 6, -1).mean(axis=1)
        ids = p.argmax(axis=1)
        conf = p[np.arange(n), ids].astype(np.float32)
        return InferenceResponse(
            model_name=self.name,
            outputs=[
                ResponseOutput(name="label", shape=[n], datatype="BYTES", data=[self.labels[i] for i in ids]),
                ResponseOutput(name="class_id", shape=[n], datatype="INT64", data=ids.astype(np.int64).tolist()),
                ResponseOutput(name="confidence", shape=[n], datatype="FP32", data=conf.tolist()),
            ],
        )
