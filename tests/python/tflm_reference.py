"""Regenerates models/kws/golden/{yes,no}.reference_uint16.json: the TFLM audio front end's raw
uint16 output, computed by TensorFlow's compiled C library (the `audio_microfrontend` op), on the
golden clips' audio with the micro_speech settings.

Not run by CI (TensorFlow is a 600 MB wheel). By hand:
    python3 -m venv /tmp/tf && /tmp/tf/bin/pip install tensorflow-cpu==2.21.0
    /tmp/tf/bin/python tests/python/tflm_reference.py
"""
import json

import numpy as np
import tensorflow as tf
from tensorflow.lite.experimental.microfrontend.python.ops import audio_microfrontend_op as fe

for name in ["yes", "no"]:
    golden = json.load(open(f"models/kws/golden/{name}.json"))
    audio = tf.constant(np.array(golden["input_audio_int16"], dtype=np.int16))
    out = fe.audio_microfrontend(
        audio, sample_rate=16000, window_size=30, window_step=20, num_channels=40,
        upper_band_limit=7500.0, lower_band_limit=125.0, smoothing_bits=10, even_smoothing=0.025,
        odd_smoothing=0.06, min_signal_remaining=0.05, enable_pcan=True, pcan_strength=0.95,
        pcan_offset=80.0, gain_bits=21, enable_log=True, scale_shift=6, left_context=0,
        right_context=0, frame_stride=1, zero_padding=False, out_scale=1, out_type=tf.uint16,
    ).numpy().astype(np.int64)
    json.dump({
        "source": "TensorFlow's compiled TFLM audio front end (tensorflow-cpu 2.21.0 wheel from PyPI, op "
                  "tensorflow.lite.experimental.microfrontend.python.ops.audio_microfrontend_op.audio_microfrontend) "
                  f"on input_audio_int16 of {name}.json, micro_speech settings, out_type uint16; produced by "
                  "tests/python/tflm_reference.py",
        "frames": int(out.shape[0]), "channels": int(out.shape[1]),
        "features_uint16": [int(v) for v in out.reshape(-1)],
    }, open(f"models/kws/golden/{name}.reference_uint16.json", "w"))
    print(name, out.shape)
